"""The robot: parameters, the equations of motion, motors, sensors, estimators, presets."""
