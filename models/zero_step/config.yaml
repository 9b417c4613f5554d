# Parameters of MLflow run 845e226bdf2c403cb9f43996147ca874, nested at the dots and typed
# (as logged, strings, in params.json).
accuracy_floor: 0.9
batch_size: 256
calibrate: true
data: /work/data/capture-v7/train
dropout: 0.1
ensemble: 1
hidden:
- 256
- 256
- 256
learning_rate: 5.0e-05
max_epochs: 200
mlflow:
  experiment: captrain
  run_name: null
  tracking_uri: sqlite:////work/data/capture-v7/mlflow.db
motion: zero_step
num_threads: 1
patience: 30
reason_targets: true
register: true
seed: 0
test_data: /work/data/capture-v7/test
threshold: 0.5
touchdown_targets: true
train_fraction: 1.0
val_fraction: 0.2
