"""The robot in MuJoCo: an independent engine that plugs into the sampled-data loop."""
