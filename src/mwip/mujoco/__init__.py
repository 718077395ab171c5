"""The robot in MuJoCo: an independent engine that plugs into the sampled-data loop.

Importing this package registers the engine as ``simulate(..., plant="mujoco")``; the
``mujoco`` module itself is imported only when a model is built (``mwip[mujoco]``).
"""

from mwip.mujoco import plant as plant
