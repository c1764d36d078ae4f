"""The skill server: hosts trained skills and answers velocity queries over Zenoh."""

from services.skill_server.registry import HostedSkill, SkillRegistry, builtin_skills
from services.skill_server.server import SkillServer, main

__all__ = ["HostedSkill", "SkillRegistry", "SkillServer", "builtin_skills", "main"]
