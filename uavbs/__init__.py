"""uavbs: RSS-based 3-D mobility of a UAV base station, learned with TRPO on Ray.

Importing the package registers the Gymnasium env `uavbs/UAVBS-v0` (single and
natively vectorised entry points).
"""

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

ENV_ID = "uavbs/UAVBS-v0"

if ENV_ID not in registry:
    register(
        id=ENV_ID,
        entry_point="uavbs.sim.env:UAVBSEnv",
        vector_entry_point="uavbs.sim.env:UAVBSVectorEnv",
        disable_env_checker=False,
    )
