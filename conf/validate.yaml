# cap-validate: check every shard of a dataset; repair=true regenerates exactly the bad ones.
# Schema: workflows/config.py ValidateConfig.
#   cap-validate out=data/generated [repair=true]
defaults:
  - validate_schema
  - _self_

out: ???                  # dataset folder (<out>/<motion>/_manifest.json) or one motion folder
repair: false             # regenerate the bad shards (config read from the manifests)
progress: true            # progress bar while repairing

ray:
  address: null           # as cap-generate
  num_cpus: null

mlflow:                   # a repair is tracked as a generation is (experiment capgen)
  tracking_uri: null      # null: sqlite:///<cwd>/mlruns/mlflow.db; or http://server:5000
  experiment: capgen
  run_name: null          # null: repair-<folder name>

hydra:
  help:                   # no "Configuration groups": conf/robot is not one of this app's
    app_name: cap-validate
    header: "cap-validate: check every shard of a data set; repair=true regenerates the bad ones"
    template: |-
      ${hydra.help.header}

      == Config ==
      Override anything in the config (foo.bar=value)

      $CONFIG

      ${hydra.help.footer}
  job:
    chdir: false
  run:
    dir: outputs/validate/${now:%Y-%m-%d}/${now:%H-%M-%S}
