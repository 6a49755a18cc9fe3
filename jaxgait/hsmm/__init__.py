"""The generic numerical core: left-to-right HSMMs, Gaussian duration pdfs,
forward-backward and Viterbi, delta windows, MLPG and the trajectory density. Imports only
the foundations (``jaxgait._types``, ``errors``, ``_linalg``): nothing gait-specific.

The public names are re-exported flat by :mod:`jaxgait`; import them from there.
"""
