# Demo: label a few built-in capture problems, print a table, save one plot; then the pipeline
# in miniature (cap-generate -> cap-train -> registry -> predictions), all under out_dir.
# Schema: workflows/config.py DemoConfig.
defaults:
  - demo_schema
  - robot: talos          # conf/robot/<name>.yaml
  - _self_

out_dir: demo_output      # plot, data/ and mlflow.db go here (relative to the current folder)
pipeline: true            # then generate zero-step data on Ray, train, register, predict
train_samples: 600        # [-] zero-step training samples (about a minute on 2 cores)
test_samples: 300         # [-] separately seeded test samples (seed + 1000)
seed: 0                   # [-]
num_cpus: null            # [-] CPUs of the in-process Ray (null: all)

hydra:
  job:
    chdir: false
  run:
    dir: outputs/demo/${now:%Y-%m-%d}/${now:%H-%M-%S}
