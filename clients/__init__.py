"""The RSDS client library: list skills, query velocities, execute skills, train.

    from clients import SkillClient
    with SkillClient() as client:
        x = [0.4, 0.1, 0.3, 1, 0, 0, 0]  # metres and a quaternion (x, y, z, w)
        xdot = client.velocity("geodesic", x)  # an array like x
        reply = client.velocity_with_version("geodesic", x)  # .xdot and .model_version

Imports no torch and no PyBullet.
"""

from clients.errors import (
    InvalidRequest,
    RemoteError,
    RequestTimeout,
    RSDSError,
    ServiceUnavailable,
    SkillNotFound,
)
from clients.pose import Pose
from clients.robot import Execution, Feedback, Result
from clients.skill_client import SkillClient, SkillInfo, SkillSummary, VersionedVelocity
from clients.teach import Demonstration, TeachSession
from clients.training import Progress, TrainingCanceled, TrainingFailed, TrainingJob

__all__ = [
    "Demonstration",
    "TeachSession",
    "Execution",
    "Feedback",
    "Pose",
    "Result",
    "InvalidRequest",
    "Progress",
    "RSDSError",
    "RemoteError",
    "RequestTimeout",
    "ServiceUnavailable",
    "SkillClient",
    "SkillInfo",
    "SkillNotFound",
    "SkillSummary",
    "TrainingCanceled",
    "TrainingFailed",
    "TrainingJob",
    "VersionedVelocity",
]
