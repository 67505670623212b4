"""nerfloc_core: the science of sampling-based localisation with radiance fields.

Datasets, cameras and rays, fields, the volume renderer, pixel samplers, pose particles,
resamplers, the likelihood, metrics, training, and one trial of the paper's Algorithm 1.
Nothing here knows about Ray, MLflow or Parquet.
"""
