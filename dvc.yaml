# The pipeline: params.yaml -> data -> models -> evaluation -> report. `make run` (dvc repro) runs it.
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

  density:
    matrix:
      env: ${envs}
    cmd: rail density --env ${item.env}
    deps:
      - data/demos/${item.env}
      - rail/models
      - rail/methods/density.py
      - rail/methods/bc.py
      - rail/stages/density.py
    params:
      - density
    outs:
      - data/density/${item.env}

  discriminator:
    matrix:
      env: ${envs}
      method: ${discriminator.methods}
    cmd: rail discriminator --env ${item.env} --method ${item.method}
    deps:
      - data/demos/${item.env}
      - data/density/${item.env}
      - rail/models
      - rail/methods/discriminator.py
      - rail/methods/losses.py
      - rail/stages/discriminator.py
    params:
      - seeds
      - discriminator
    outs:
      - data/discriminator/${item.env}/${item.method}
    plots:
      - metrics/discriminator/${item.env}/${item.method}.tsv:
          cache: false
          x: step

  policy:
    matrix:
      env: ${envs}
      method: ${policy.methods}
    cmd: rail policy --env ${item.env} --method ${item.method}
    deps:
      - data/demos/${item.env}
      - data/density/${item.env}
      - data/discriminator/${item.env}
      - rail/models
      - rail/methods/bc.py
      - rail/methods/losses.py
      - rail/stages/policy.py
    params:
      - seeds
      - policy
    outs:
      - data/policy/${item.env}/${item.method}

  evaluate:
    matrix:
      env: ${envs}
      method: ${policy.methods}
    cmd: rail evaluate --env ${item.env} --method ${item.method}
    deps:
      - data/density/${item.env}
      - data/policy/${item.env}/${item.method}
      - rail/evaluation.py
      - rail/envs.py
      - rail/stages/evaluate.py
    params:
      - evaluate
    outs:
      - data/evaluation/${item.env}/${item.method}.json

  report:
    cmd: rail report
    deps:
      - data/evaluation
      - rail/stages/report.py
      - rail/paper.py
    params:
      - envs
      - policy.methods
      - evaluate.noise_spaces
    metrics:
      - metrics/offline.json:
          cache: false
      - metrics/offline_raw.json:
          cache: false
    outs:
      - reports/offline.md:
          cache: false
