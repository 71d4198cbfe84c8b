"""jaxwalk: energy-optimal walking gaits for biped robots.

Names are re-exported lazily (PEP 562), so `import jaxwalk.report` or `jaxwalk.config` stays free
of jax: the report reads saved files only, and configs are checked before anything compiles.
"""

import importlib

_EXPORTS = {
    "GaitLibrary": "jaxwalk.library",
    "Robot": "jaxwalk.robot",
    "RobotError": "jaxwalk.robot",
    "load_robot": "jaxwalk.robot",
    "StanceDynamics": "jaxwalk.dynamics",
    "stance_dynamics": "jaxwalk.dynamics",
    "stance_dynamics_jit": "jaxwalk.dynamics",
    "StanceKinematics": "jaxwalk.kinematics",
    "stance_kinematics": "jaxwalk.kinematics",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'jaxwalk' has no attribute {name!r}")
