"""Systems plugged into the engine: each builds a :class:`~sts_core.description.ProblemDescription`.

- ``sts``: the paper's sit-to-stand model under the finite-horizon LQR, a plug-in (:mod:`.sts`: its
  configuration is :mod:`.sts.configuration`);
- ``pendulum``: CORA's pendulum benchmark under PD control with a feed-forward, a model file
  (``models/pendulum.py``, run by ``models/pendulum.toml``);
- ``three_link``: a planar three-link arm (a mass matrix, ``m.solve``) under the finite-horizon LQR the tool
  designs along its planned motion, with an uncertain initial angle (``models/three_link.py``).

Adding a system adds its entry here, and nothing in the workflow.
"""

from importlib import resources

BUILTIN_PLUGINS = {"sts": "sts_core.systems.sts.configuration"}  # name → the module whose PLUGIN it is
BUILTIN_MODELS = {name: str(resources.files("sts_core.systems.models").joinpath(f"{name}.py"))
                  for name in ("pendulum", "three_link")}
