"""C export of the built-in controllers and of the firmware's sensing and actuation."""
