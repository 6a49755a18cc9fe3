"""Motion and rotations: exponential maps and matrices, forward kinematics, ``Motion`` /
``Skeleton``, the one foot/side finder, rig conventions, the root rebuild from foot contacts.

The public names are re-exported flat by :mod:`jaxgait`; import them from there.
"""
