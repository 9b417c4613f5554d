# cap-register: copy a registered classifier into the shipped models folder (the fallback of
# captrain.inference). Schema: workflows/config.py RegisterConfig.
#   cap-register motion=zero_step              # the champion
#   cap-register motion=all version=null out=models
defaults:
  - register_schema
  - _self_

motion: zero_step         # a motion or all
version: null             # null: the champion alias
out: models               # <out>/capturability-<motion>/ (MLflow model folder)
tracking_uri: null        # null: sqlite:///<cwd>/mlruns/mlflow.db

hydra:
  job:
    chdir: false
  run:
    dir: outputs/register/${now:%Y-%m-%d}/${now:%H-%M-%S}
