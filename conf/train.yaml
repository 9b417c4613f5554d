# cap-train: train the capturability classifier. Schema: workflows/config.py TrainConfig.
#   cap-train motion=zero_step data=data/capture-v1/train test_data=data/capture-v1/test
#   cap-train motion=all data=... test_data=...
#   cap-train -m motion=zero_step data=... test_data=... ensemble=1,5   # one MLflow run per job
#   cap-train -m data=... test_data=... model.hidden_units=128,256 train.lr=5e-5,1e-4
defaults:
  - train_schema
  - _self_

motion: zero_step         # zero_step | one_step_foot | one_step_palm_same | one_step_palm_opposite | all
data: ???                 # dataset folder <data>/<motion>/ (train + validation by sample_id hash)
test_data: ???            # separately seeded test dataset <test_data>/<motion>/
extra_data: []            # dataset folders for training rows only (e.g. cap-generate focus.model=...)
hidden: [256, 256, 256]   # [-] units of the hidden ReLU layers (original code: 3 layers of 160-256)
dropout: 0.1              # [-] between layers (paper)
learning_rate: 5.0e-5     # [-] Adam (paper)
batch_size: 256           # [-]
max_epochs: 200           # [-] per member
patience: 30              # [-] epochs without a better validation loss (10 stopped the 100k
                          # zero-step run at epoch 89; 30: best epoch 112, accuracy 96.8 -> 97.1 %)
val_fraction: 0.2         # [-] share of sample_id hashes in validation
train_fraction: 1.0       # [-] share of the dataset used at all (nested subsets by a salted
                          # sample_id hash, for learning curves), split as the whole would be
ensemble: 1               # [-] K networks, mean probability
calibrate: true           # temperature scaling on the validation split
threshold: 0.5            # [-] predicted captured when probability >= threshold
operating_specificity: null  # [-] also log test metrics (operating_point.*) at the threshold
                          # where the validation specificity reaches this, e.g. 0.96
seed: 0                   # [-] member k uses seed + k
touchdown_targets: true   # one-step: also learn "captured with touch-down <= 0.2 s / 0.4 s"
                          # (auxiliary outputs; the capture output alone is used)
reason_targets: true      # also learn the labeler's reason (captured / which check failed),
                          # an auxiliary softmax output
lr_plateau_patience: 0    # [-] P: after more than P epochs without progress the learning rate is
                          # multiplied by lr_plateau_factor; a member stops after two such cuts
                          # in a row (0: constant, the paper; at most patience - 2)
lr_plateau_factor: 0.2    # [-]
num_threads: 1            # [-] torch.set_num_threads for the job (restored after)
register: true            # register capturability-<motion>, apply the champion rule
accuracy_floor: 0.9       # [-] test accuracy needed to become champion
min_test_samples: 5000    # [-] test samples needed per motion (5,000: accuracy known to about
                          # half a point; lower it for a small experiment)
allow_labeler_mismatch: false  # score on a test set of other labeler/robot settings than data
allow_incomplete_data: false   # train on the finished shards of a data set still generating
                               # (each validated; the run logs how many of the planned ones)
model:
  hidden_units: null      # [-] width of every hidden layer, replacing hidden's widths (the
                          # sweep name: cap-train -m model.hidden_units=128,256 train.lr=5e-5,1e-4)
train:
  lr: null                # [-] Adam step size, replacing learning_rate (the sweep name)

mlflow:
  tracking_uri: null      # null: sqlite:///<cwd>/mlruns/mlflow.db; or http://server:5000
  experiment: captrain
  run_name: null          # null: train-<motion> (train-<motion>-job<n> in a sweep)

hydra:
  help:                   # no "Configuration groups": conf/robot is not one of this app's
    app_name: cap-train
    header: "cap-train: train the capturability classifiers and register them in MLflow (README: Training the classifiers)"
    template: |-
      ${hydra.help.header}

      == Config ==
      Override anything in the config (foo.bar=value)

      $CONFIG

      ${hydra.help.footer}
  job:
    chdir: false
  run:
    dir: outputs/train/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/train/${now:%Y-%m-%d}/${now:%H-%M-%S}
