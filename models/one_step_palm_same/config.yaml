# Parameters of MLflow run 01f04d5c79e04b50bd752f1f2d3f2157, nested at the dots and typed
# (as logged, strings, in params.json).
accuracy_floor: 0.9
allow_incomplete_data: false
allow_labeler_mismatch: false
batch_size: 256
calibrate: true
data: /work/data/capture-v10/train
dropout: 0.1
ensemble: 3
extra_data: []
hidden:
- 128
- 128
- 128
learning_rate: 0.001
lr_plateau_factor: 0.2
lr_plateau_patience: 5
max_epochs: 400
min_test_samples: 5000
mlflow:
  experiment: captrain
  run_name: null
  tracking_uri: sqlite:////work/data/capture-v10/train-mlflow.db
model:
  hidden_units: 128
motion: one_step_palm_same
num_threads: 1
operating_specificity: 0.96
patience: 30
reason_targets: true
register: true
seed: 0
test_data: /work/data/capture-v10/test
threshold: 0.5
touchdown_targets: true
train:
  lr: 0.001
train_fraction: 1.0
val_fraction: 0.2
