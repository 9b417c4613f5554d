# cap-label: label capture problems (JSONL in, JSONL out). Schema: workflows/config.py LabelConfig.
#   cap-label problems=problems.jsonl out=labels.jsonl [robot=g1] [plot=true]
defaults:
  - label_schema
  - robot: talos          # conf/robot/<name>.yaml
  - _self_

problems: ???             # input JSONL, one problem per line (relative to the current folder)
out: ???                  # output JSONL, one label per input line, written atomically
plot: false               # one PNG per problem under plot_dir
plot_dir: null            # default: <out folder>/<out stem>_plots
qp_backend: piqp          # piqp | proxsuite
dt: 0.1                   # [s] knot spacing

hydra:
  job:
    chdir: false          # keep the caller's folder: relative paths mean what they say
  run:
    dir: outputs/label/${now:%Y-%m-%d}/${now:%H-%M-%S}
