"""The PyTorch side of `make bench-policy`: the same network, chunks and recipe as a dpdata run,
trained by PyTorch, written as a run folder that `dpdata eval` rolls out like any other.

    .venv-torch/bin/python bench/train_policy_torch.py --dataset DATASET --like DPDATA_RUN --out RUN

`--like` names a dpdata run trained on DATASET: its run.json gives the network (`model`), the objective (DDPM only), steps, batch size, seed, AdamW settings, warmup and the
validation episodes, and is copied to RUN/run.json with this run's loss history. What is shared
with dpdata is the recipe, not the random streams: batches are shuffled epochs of the training rows
(torch.randperm per epoch, as a DataLoader with shuffle=True), noise and timesteps come from torch's
generator, and the initial weights from torch's default init. The loop is diffusion_policy's
(train_diffusion_unet_lowdim_workspace): add_noise with squaredcos_cap_v2 over 100 steps, MSE on the
noise, AdamW, diffusers' cosine schedule with warmup stepped once per optimizer step, and
EMAModel's decay (power 0.75, at most 0.9999) after every step. RUN/ema.safetensors and
RUN/model.safetensors hold the EMA and raw weights under diffusion_policy's state_dict names.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import sys
import time

import numpy as np
import pyarrow.parquet as pq
import torch
import torch.nn.functional as F
from safetensors.torch import save_file

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "train", "python"))
sys.path.insert(0, HERE)
from train_step_torch import NUM_TRAIN_TIMESTEPS, add_noise, squaredcos_cap_v2_alphas_cumprod  # noqa: E402
from unet_torch import ConditionalUnet1D, n_params  # noqa: E402


def flat_column(table, name: str) -> np.ndarray:
    """A fixed-size list column as a (rows, width) float32 array."""
    column = table.column(name).combine_chunks()
    while hasattr(column, "flatten"):
        column = column.flatten()
    return np.asarray(column, dtype=np.float32).reshape(table.num_rows, -1)


def read_chunks(dataset: str):
    """The chunk rows of a dpdata dataset: episode of each row, obs and action, both normalized."""
    meta = json.load(open(os.path.join(dataset, "dpdata", "chunks.json")))
    episodes, obs, action = [], [], []
    for name in meta["files"]:
        table = pq.read_table(os.path.join(dataset, name), columns=["episode_index", "obs", "action"])
        episodes.append(np.asarray(table.column("episode_index"), dtype=np.int64))
        obs.append(flat_column(table, "obs"))
        action.append(flat_column(table, "action"))
    return meta["spec"], np.concatenate(episodes), np.concatenate(obs), np.concatenate(action)


def network(model: dict) -> ConditionalUnet1D:
    """The network of a run.json's `model`."""
    return ConditionalUnet1D(
        model["input_dim"],
        model["global_cond_dim"],
        diffusion_step_embed_dim=model["step_embed_dim"],
        down_dims=model["down_dims"],
        kernel_size=model["kernel_size"],
        n_groups=model["groups"],
    )


def lr_factor(step: int, warmup: int, total: int) -> float:
    """diffusers' get_cosine_schedule_with_warmup (num_cycles 0.5)."""
    if step < warmup:
        return step / max(1, warmup)
    progress = (step - warmup) / max(1, total - warmup)
    return max(0.0, 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0))))


def ema_decay(optimization_step: int) -> float:
    """diffusion_policy's EMAModel.get_decay (update_after_step 0, inv_gamma 1, power 0.75)."""
    step = max(0, optimization_step - 1)
    if step <= 0:
        return 0.0
    return min(max(1 - (1 + step) ** -0.75, 0.0), 0.9999)


def state_dict_f32(net) -> dict:
    return {k: v.detach().to(torch.float32).contiguous() for k, v in net.state_dict().items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--like", required=True, help="a dpdata run trained on --dataset")
    ap.add_argument("--out", required=True)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--log-every", type=int, default=500)
    args = ap.parse_args()

    torch.set_num_threads(args.threads)
    run = json.load(open(os.path.join(args.like, "run.json")))
    if run["objective"] != {"kind": "ddpm"}:
        sys.exit(f"{args.like}: only DDPM runs have a torch reference, not {run['objective']}")
    settings, opt_cfg = run["settings"], run["settings"]["optimizer"]
    spec, episodes, obs, action = read_chunks(args.dataset)
    assert spec == run["spec"], "the run was trained on other chunks than --dataset's"
    horizon, action_dim = spec["pred_horizon"], spec["codec"]["action_dim"]
    val = np.isin(episodes, np.asarray(run["val_episodes"], dtype=np.int64))
    train_rows = np.flatnonzero(~val)
    val_rows = np.flatnonzero(val)[:: max(1, math.ceil(val.sum() / 1024))]
    obs_t = torch.from_numpy(obs)
    act_t = torch.from_numpy(action).reshape(-1, horizon, action_dim)

    seed, steps, batch = settings["seed"], settings["steps"], settings["batch_size"]
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    net = network(run["model"])
    ema = copy.deepcopy(net).requires_grad_(False)
    ac = squaredcos_cap_v2_alphas_cumprod(NUM_TRAIN_TIMESTEPS)
    opt = torch.optim.AdamW(
        net.parameters(),
        lr=opt_cfg["lr"],
        betas=(opt_cfg["beta1"], opt_cfg["beta2"]),
        eps=opt_cfg["eps"],
        weight_decay=opt_cfg["weight_decay"],
    )
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, settings["warmup"], steps))

    def loss_of(model, rows, generator) -> torch.Tensor:
        x0, cond = act_t[rows], obs_t[rows]
        noise = torch.randn(x0.shape, generator=generator)
        t = torch.randint(0, NUM_TRAIN_TIMESTEPS, (len(rows),), generator=generator)
        return F.mse_loss(model(add_noise(x0, noise, t, ac), t, cond), noise)

    @torch.no_grad()
    def validation() -> float | None:
        if len(val_rows) == 0:
            return None
        vgen = torch.Generator().manual_seed(seed ^ 0x56414C4944)
        net.eval()
        total = sum(
            loss_of(net, torch.from_numpy(val_rows[i : i + batch]), vgen).item() * len(val_rows[i : i + batch])
            for i in range(0, len(val_rows), batch)
        )
        net.train()
        return total / len(val_rows)

    history, order, cursor = [], torch.empty(0, dtype=torch.long), 0
    window, window_steps, started = 0.0, 0, time.perf_counter()
    net.train()
    for step in range(steps):
        if cursor >= len(order):
            order = torch.from_numpy(train_rows)[torch.randperm(len(train_rows), generator=gen)]
            cursor = 0
        rows = order[cursor : cursor + batch]
        cursor += batch
        loss = loss_of(net, rows, gen)
        loss.backward()
        lr = opt.param_groups[0]["lr"]
        opt.step()
        opt.zero_grad(set_to_none=True)
        sched.step()
        decay = ema_decay(step)
        with torch.no_grad():
            for e, p in zip(ema.parameters(), net.parameters()):
                e.mul_(decay).add_(p, alpha=1 - decay)
        window += loss.item()
        window_steps += 1
        done = step + 1
        if done % args.log_every == 0 or done == steps:
            point = {"step": done, "loss": window / window_steps, "val_loss": validation(), "lr": lr}
            history.append(point)
            print(f"step {done} loss {point['loss']:.5f} val_loss {point['val_loss']} "
                  f"({time.perf_counter() - started:.0f} s)", file=sys.stderr, flush=True)
            window, window_steps = 0.0, 0

    os.makedirs(args.out, exist_ok=True)
    save_file(state_dict_f32(ema), os.path.join(args.out, "ema.safetensors"))
    save_file(state_dict_f32(net), os.path.join(args.out, "model.safetensors"))
    run.update(step=steps, history=history, dataset=args.dataset)
    run.pop("budget", None)
    with open(os.path.join(args.out, "run.json"), "w") as f:
        json.dump(run, f, indent=2)
    print(json.dumps({"run": args.out, "params": n_params(net), "steps": steps,
                      "seconds": time.perf_counter() - started, "torch": torch.__version__}))


if __name__ == "__main__":
    main()
