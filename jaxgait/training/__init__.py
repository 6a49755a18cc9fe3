"""Training: EM of the average model, checkpoints, CMLLR/CSMAPLR + MAP adaptation and
adaptive training, the whole ``train_gait_models`` pipeline.

The public names are re-exported flat by :mod:`jaxgait`; import them from there.
"""
