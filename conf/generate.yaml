# cap-generate: sample, label and shard capture problems on Ray.
# Schema: workflows/config.py GenerateConfig.
#   cap-generate motion=zero_step samples=10000 seed=0 out=data/generated
#   cap-generate motion=all ray.address=auto mlflow.tracking_uri=http://server:5000
defaults:
  - generate_schema
  - robot: talos          # conf/robot/<name>.yaml
  - _self_

motion: zero_step         # zero_step | one_step_foot | one_step_palm_same | one_step_palm_opposite | all
samples: 1000             # [-] samples per motion
seed: 0                   # [-] root seed; shard i uses SeedSequence(seed).spawn(n)[i]
shard_size: 200           # [-] samples per shard = per Ray task
out: data/generated       # shards go to <out>/<motion>/part-*.parquet (relative to the current folder)
qp_backend: piqp          # piqp | proxsuite
dt: 0.1                   # [s] knot spacing
max_iterations: 20        # [-] the optimiser's iteration budget: iterations at most,
torque_slack: 10.0        # [-]   iterate on while a joint torque is over its limit by at most this factor,
consensus_slack: 5.0      # [-]   and while the consensus errors are within this many tolerances
reuse: null               # a dataset of these settings with a budget at most this one: copy the labels
                          #   this budget reproduces, label the rest (capgen/reuse.py); null: label all
max_in_flight: null       # [-] Ray tasks in flight; null: 2x the cluster's CPUs
progress: true            # progress bar (samples, rate, ETA) on stderr

focus:                    # boundary-focused sampling (captrain/focus.py); for extra training rows only
  model: null             # null: uniform; models:/capturability-<motion>@champion, or a model folder
  candidates: 4           # [-] problems drawn per sample kept
  rule: weighted          # weighted: drawn with weights p(1-p) | nearest: p nearest 0.5
  tracking_uri: null      # registry of a models:/ URI; null: mlflow.tracking_uri

ray:
  address: null           # null: Ray in this process; auto: this node's cluster; ray://host:10001
  num_cpus: null          # CPUs of the in-process Ray; null: all

mlflow:
  tracking_uri: null      # null: sqlite:///<cwd>/mlruns/mlflow.db; or http://server:5000
  experiment: capgen
  run_name: null          # null: generate-<motion>-<seed>

hydra:
  job:
    chdir: false          # keep the caller's folder: relative paths mean what they say
  run:
    dir: outputs/generate/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/generate/${now:%Y-%m-%d}/${now:%H-%M-%S}
