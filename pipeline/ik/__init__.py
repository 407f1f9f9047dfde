"""Numerical inverse kinematics, one solver per module:

- :mod:`pipeline.ik.dls`: damped least squares on torch, batched (:class:`~pipeline.ik.dls.Solver`);
- :mod:`pipeline.ik.multistart`: many seeds per target on that solver (labelling, the baseline);
- :mod:`pipeline.ik.lm`: Levenberg-Marquardt in float64 NumPy/pinocchio (solve() and refine()).
"""
