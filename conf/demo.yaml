# Demo: label a few built-in capture problems, print a table, save one plot.
# Schema: workflows/config.py DemoConfig.
defaults:
  - demo_schema
  - robot: talos          # conf/robot/<name>.yaml
  - _self_

out_dir: demo_output      # the plot goes here (relative to the current folder)

hydra:
  job:
    chdir: false
  run:
    dir: outputs/demo/${now:%Y-%m-%d}/${now:%H-%M-%S}
