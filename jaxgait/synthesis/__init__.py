"""Synthesis and control: interpolation and mixes, joint limits, single and batched
synthesis, speed and style fitting, speed profiles.

The public names are re-exported flat by :mod:`jaxgait`; import them from there.
"""
