"""`rail discriminator`: the discriminator of one method (its module's `discriminator_loss`), one per seed."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from rail.config import Params
from rail.data.offline import load_offline
from rail.io import atomic_dir, atomic_path
from rail.methods.density import DensityModel
from rail.methods.discriminator import fit_discriminator
from rail.methods.offline import method_module, method_settings
from rail.models.nets import save_model
from rail.paths import demos_dir, density_dir, discriminator_dir
from rail.telemetry.tables import write_tsv


def run_discriminator(params: Params, env_id: str, method: str) -> str:
    start = time.monotonic()
    cfg = params.discriminator
    data = load_offline(demos_dir(env_id), env_id)
    density_path = density_dir(env_id) / "density.npz"
    density = DensityModel.load(density_path)
    density.check(data, density_path)
    fitted = fit_discriminator(
        data,
        density,
        method,
        method_module(method).discriminator_loss(cfg, method_settings(method, params.methods)),
        cfg,
        seeds=list(params.seeds),
        desc=f"discriminator {env_id} {method}",
    )
    out = discriminator_dir(env_id, method)
    with atomic_dir(out) as work:
        save_model(work / "model.pt", fitted.disc, {"method": method, "fingerprint": data.fingerprint})
        with (work / "weights.npz").open("wb") as fh:
            np.savez(fh, d=fitted.d.astype(np.float32), fingerprint=np.array(data.fingerprint))
        summary = {"env_id": env_id, "method": method, "final": fitted.log[-1], **fitted.report}
        (work / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    with atomic_path(Path("metrics") / "discriminator" / env_id / f"{method}.tsv") as tmp:
        write_tsv(tmp, fitted.log)
    final = fitted.log[-1]
    return (
        f"discriminator {env_id} {method}: {len(params.seeds)} seeds x {cfg.steps} steps | held-out acc "
        f"expert {final['disc_acc_expert']:.2f} supp {final['disc_acc_supp']:.2f} | |d-eta| "
        f"{final['mean_abs_d_minus_eta']:.3f} | ESS/batch64 {fitted.report['effective_per_batch_64']:.1f} | "
        f"{time.monotonic() - start:.0f} s -> {out}"
    )
