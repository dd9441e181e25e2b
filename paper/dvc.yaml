# The paper grid, a pipeline apart from the quick default one: `make paper` (dvc repro paper/dvc.yaml).
# Its per-cell results accumulate in results/paper (git-tracked, persist: DVC never deletes them), so the
# stage always runs and `rail paper` computes only the cells that are missing; the executor
# ($RAIL_EXECUTOR: local or ray) enters no hash.
stages:
  paper:
    wdir: ..
    cmd: rail paper
    always_changed: true
    deps:
      - rail
    params:
      - paper.yaml:
      - params.yaml:
          - demos
          - density
          - discriminator
          - policy
          - evaluate
    outs:
      - results/paper:
          persist: true
          cache: false
      - reports/paper.md:
          cache: false
      - reports/paper:
          cache: false
    metrics:
      - metrics/paper/offline.json:
          cache: false
      - metrics/paper/coverage.json:
          cache: false
      - metrics/paper/online.json:
          cache: false
