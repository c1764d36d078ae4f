"""The RSDS client library: list skills, query velocities, execute skills, train.

    from clients import SkillClient
    with SkillClient() as client:
        xdot = client.velocity("geodesic", [0.4, 0.1, 0.3, 1, 0, 0, 0])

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
from clients.skill_client import SkillClient, SkillInfo, SkillSummary
from clients.training import Progress, TrainingCanceled, TrainingFailed, TrainingJob

__all__ = [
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
]
