"""Training data: step detection and labels, training-data checks, the one take conversion
(joints, slicing to steps, heading, reference frames), the embedded synthetic walker.

The public names are re-exported flat by :mod:`jaxgait`; import them from there.
"""
