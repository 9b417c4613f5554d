# cap-reach: measure a robot's reach and write it into conf/robot/<robot>.yaml
#   cap-reach robot=talos
defaults:
  - reach_schema
  - robot: talos          # conf/robot/<name>.yaml, the file that is written
  - _self_

hydra:
  job:
    chdir: false
  run:
    dir: outputs/reach/${now:%Y-%m-%d}/${now:%H-%M-%S}
