"""The sampled-data loop: scenarios and scenario files, speed profiles, the loop, results.

- :mod:`~mwip.sim.scenario`: what a run is apart from the controller (``Scenario``,
  ``SensorModel``, ``EstimatorModel``, ``Pulse``);
- :mod:`~mwip.sim.protocol`, :mod:`~mwip.sim.profiles`: the experiment protocol and its
  TOML files, the command profiles;
- :mod:`~mwip.sim.slots`: the layout of every packed array of the loop, each derived
  from one ``(name, width)`` table;
- :mod:`~mwip.sim.inputs`: what the compiled loop reads (``LoopInputs``), window by
  window, and the memory a run needs;
- :mod:`~mwip.sim._kernels`: the compiled loop. One sample is written once there, as
  two halves around the controller (``sample_start``, ``sample_end``); the compiled
  loop, the numba-controller loop, the Python-controller loop, the batch kernel and the
  environments all run a sample through them. The module docstring says why the
  controller's pieces are passed to the one loop as arguments rather than built into
  it by a factory (numba's on-disk cache);
- :mod:`~mwip.sim.loop`: ``simulate``, its runners and the plant registry;
- :mod:`~mwip.sim.result`, :mod:`~mwip.sim.metrics`: the outcome of a run and its
  metrics; :mod:`~mwip.sim.batch`: many runs at once, metrics only.
"""
