"""Deployment: launch-file parsing (:mod:`.spec`) and process supervision (:mod:`.supervisor`).

The CLI is :mod:`plantnbv.system.launch` (``plantnbv launch``); docs/deploy.md describes the
multi-host setup.
"""

from plantnbv.system.deploy.errors import DeployError
from plantnbv.system.deploy.spec import ROLES, LaunchSpec, ProcessSpec, load_launch_file
from plantnbv.system.deploy.supervisor import Supervisor

__all__ = ["ROLES", "DeployError", "LaunchSpec", "ProcessSpec", "Supervisor", "load_launch_file"]
