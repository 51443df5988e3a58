"""The physics simulation (MuJoCo): the model made from a package's own URDF
(:mod:`.physics_model`: meshes through the package path, DAE converted once and cached
(:mod:`.mesh_convert`), one position servo per actuated joint, gravity compensation, mimic
joints as equality constraints, the scene (a floor and a light, or ``scene:=``) and its
cameras, and the scene's success regions for ``plem eval``).

The RT driver's ``mujoco`` backend (rt.backends.physics_arm) steps it; the camera component
renders it; ``plem-launch simulator:=mujoco`` and ``plem validate-description`` build and
check it. ``mujoco`` is the ``sim`` extra: :func:`.physics_model.mujoco_module` says how to
install it when it is missing.

May import: description and the core. Never zenoh or the bus: the nodes publish.
"""
