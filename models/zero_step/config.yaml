# Parameters of MLflow run f550da54c2a645f7b3d5b39ac3941a0b, nested at the dots and typed
# (as logged, strings, in params.json).
accuracy_floor: 0.9
batch_size: 256
calibrate: true
data: /work/data/capture-v6/train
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
  tracking_uri: sqlite:////work/data/capture-v6/mlflow.db
motion: zero_step
num_threads: 1
patience: 30
register: true
seed: 0
test_data: /work/data/capture-v6/test
threshold: 0.5
val_fraction: 0.2
