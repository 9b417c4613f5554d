# cap-ship: copy registered classifiers into the shipped models folder models/<motion>/ (the
# fallback of captrain.inference; loads with plain mlflow.pyfunc.load_model). Schema:
# workflows/config.py ShipConfig. Layout of a folder: models/README.md.
#   cap-ship motion=zero_step                 # the champion -> models/zero_step/
#   cap-ship motion=all                       # the four champions
#   cap-ship motion=zero_step version=3 tracking_uri=http://server:5000
defaults:
  - ship_schema
  - _self_

motion: zero_step         # a motion or all
version: null             # null: the version `alias` points to (one motion only otherwise)
alias: champion           # alias shipped when version is null
out: models               # <out>/<motion>/: MLflow model folder + metrics.json, params.json, config.yaml, registered.json
tracking_uri: null        # null: sqlite:///<cwd>/mlruns/mlflow.db

hydra:
  help:                   # no "Configuration groups": conf/robot is not one of this app's
    app_name: cap-ship
    header: "cap-ship: copy registered classifiers into models/<motion>/"
    template: |-
      ${hydra.help.header}

      == Config ==
      Override anything in the config (foo.bar=value)

      $CONFIG

      ${hydra.help.footer}
  job:
    chdir: false
  run:
    dir: outputs/ship/${now:%Y-%m-%d}/${now:%H-%M-%S}
