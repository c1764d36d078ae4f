"""The simulator service: a PyBullet Panda executing skills over Zenoh."""
