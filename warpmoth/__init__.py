"""warpmoth: batched hybrid dynamic model of an insect-like flapping-wing MAV with soft wings
(Belkhiri, Porez & Boyer, ROBIO 2012) on NVIDIA Warp.

Library API::

    import warpmoth
    scene = warpmoth.load_scene("hawkmoth")
    sim = warpmoth.Simulator(scene, batch=1024, device="cpu")
    result = sim.run(periods=5)
"""

from .model import Model, per_instance_keys
from .scene import SCHEMA, Scene, SceneError, builtin_scenes, load_scene, parse_override
from .simulator import Result, Simulator, State
from .usd import export_usd  # pxr is imported only when called

__version__ = "0.1.0"
__all__ = ["Model", "Result", "SCHEMA", "Scene", "SceneError", "Simulator", "State", "builtin_scenes",
           "export_usd", "load_scene", "parse_override", "per_instance_keys"]
