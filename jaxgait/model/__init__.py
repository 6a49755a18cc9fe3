"""The gait model: ``GaitModel`` (step models x states, duration and observation pdfs).

The public names are re-exported flat by :mod:`jaxgait`; import them from there.
"""
