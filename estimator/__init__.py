"""itire estimator layer: strain -> revolutions -> per-revolution Fz, Fx, speed.

No python-can here. Modules (pure functions, thin classes where state is real):

* :mod:`itire.estimator.segmentation` -- :class:`~itire.estimator.segmentation.RevolutionSegmenter`
  (incremental, per wheel; angle reference or period-tracking strain peaks; gaps split the
  revolution they fall in) and :func:`~itire.estimator.segmentation.segment_record`.
* :mod:`itire.estimator.sbfe` -- the SBFE of Eqs. 16-22, literal (``sbfe-paper``) and fixed
  (``sbfe``): :func:`~itire.estimator.sbfe.estimate_revolution`. Blind on bending strain.
* :mod:`itire.estimator.frtm_fit` -- FRTM-fit, variable projection over precomputed unit strain
  responses: :func:`~itire.estimator.frtm_fit.fit_model` (cached),
  :class:`~itire.estimator.frtm_fit.FrtmFitter`.
* :mod:`itire.estimator.regenerate` -- strain regenerated from an estimate, R^2 / rms.
* :mod:`itire.estimator.fusion` -- channels of one wheel -> ``fused`` (median/MAD, weighted mean).
* :mod:`itire.estimator.smoothing` -- random-walk Kalman filter (causal) and RTS smoother (filterpy).
* :mod:`itire.estimator.calibrate` -- SBFE gain ``(kw + kv)/y``; FRTM ``y`` (and ``kw, kv``).
* :mod:`itire.estimator.metrics` -- the paper's per-level mean-trend error.
* :mod:`itire.estimator.pipeline` -- :func:`~itire.estimator.pipeline.estimate_record` /
  :func:`~itire.estimator.pipeline.run_record`: what the CLI, ``itire paper``, the replay and the
  service call.
"""
