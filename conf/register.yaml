# cap-register: register shipped model folders (models/<motion>/, written by cap-ship) into a
# registry as capturability-<motion>, with the version tags of training and the champion rule
# (captrain.registry.promote_if_better). Schema: workflows/config.py RegisterConfig.
#   cap-register models/                      # every models/<motion>/ (= models=models/)
#   cap-register models/zero_step             # one folder
#   cap-register models/ tracking_uri=http://server:5000 accuracy_floor=0.95
defaults:
  - register_schema
  - _self_

models: models            # folder of shipped models, or one model folder
tracking_uri: null        # null: sqlite:///<cwd>/mlruns/mlflow.db
experiment: captrain      # runs register-shipped-<motion> log the folder as their `model` artifact
accuracy_floor: 0.9       # [-] test accuracy needed to become champion (as cap-train)

hydra:
  help:                   # no "Configuration groups": conf/robot is not one of this app's
    app_name: cap-register
    header: "cap-register: register the shipped models/ folders into an MLflow registry"
    template: |-
      ${hydra.help.header}

      == Config ==
      Override anything in the config (foo.bar=value)

      $CONFIG

      ${hydra.help.footer}
  job:
    chdir: false
  run:
    dir: outputs/register/${now:%Y-%m-%d}/${now:%H-%M-%S}
