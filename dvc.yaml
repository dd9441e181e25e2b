# The pipeline: params.yaml -> data -> models -> evaluation. `make run` (dvc repro) runs it.
stages:
  demos:
    matrix:
      env: ${envs}
    cmd: rail demos --env ${item.env}
    deps:
      - rail/data
      - rail/envs.py
      - rail/stages/demos.py
    params:
      - demos
    outs:
      - data/demos/${item.env}
