"""Diffusion Policy speed: training throughput per encoder, CPU speed-ups, control-step latency.

Everything runs side by side in one process (interleaved A B A B ... repeats, medians, ratios
to Vanilla), because the 2-core machine is shared and noisy.

1. Training throughput: one Adam step of ``DiffusionPolicy.compute_loss`` (encoder + UNet,
   forward + backward + update), samples/s, per encoder, at the CPU setting
   (``PolicyConfig()``: width-16 GroupNorm ResNet-18, 84 px crops of 96 px, UNet 64-128-256,
   batch 64) and at the paper setting (``PolicyConfig.paper()``: 224 px crops of 256 px, full
   ResNet-18, UNet 256-512-1024; a smaller batch, see ``--paper-batch``).
2. CPU variants of the CPU-setting step (GeoProp): float32, bf16 autocast of the whole step,
   bf16 autocast of the backbone only (FK, projection, FiLM, fusion and UNet stay float32),
   the same with channels_last, and ``torch.compile`` of the backbone (compile time apart).
   "Safe" is checked: losses of the same batches stay finite and close to float32, and the
   projected EE pixels are compared with float32.
3. Control-step latency: ``predict_action`` at batch 1 (eval, no_grad; preprocessing, encoder
   and DDIM sampling) with 10 and 100 DDIM steps, GeoProp vs Vanilla, as trained (``eager``),
   after ``optimize_for_inference(compile_unet=True)`` (``optimized``) and, at 10 steps, after
   ``optimize_for_inference(compile_step=True)`` (``compiled step``: the encoder's ``encode`` and
   the whole DDIM chain compiled), and where the time goes
   (encoder vs one UNet call). ``--latency-threads 1 2`` times every row at 1 and at 2 torch
   threads, interleaved (the breakdown uses the first count).
4. What the latency target would take (``--sections unet``): GeoProp's ``predict_action`` at
   batch 1 with 10 DDIM steps for the CPU setting's UNet (64-128-256, kernel 5) and smaller
   ones, each eager and with the UNet traced and frozen for inference (``torch.jit.trace`` +
   ``torch.jit.freeze`` + ``torch.jit.optimize_for_inference``), and with the library's CPU
   inference path (``matmul``: ``DiffusionPolicy.optimize_for_inference()``, i.e. convolutions
   as unfold + matmul and the stem's channels-last max-pool); the CPU setting's UNet also with
   ``torch.compile`` (inductor; its compile time is printed apart), with and without the matmul
   convolutions (``matmul+compiled`` sets only those, not the pool). Every variant's UNet output
   is checked against the eager one's on the same input.
5. Kernels (``--sections kernels``): the operators ``optimize_for_inference`` computes another
   way, against PyTorch's (or diffusers') own on the same input: each Conv1d and ConvTranspose1d
   shape of the CPU setting's UNet at batch 1 and 2 (``TemporalConv1d`` and
   ``TemporalConvTranspose1d`` as unfold + matmul), the ResNet stem's max-pool
   (``ChannelsLastMaxPool2d``) at batch 1 (2 frames) and at the training batch, and one DDIM
   update (``DDIMUpdate`` against ``DDIMScheduler.step``).
6. Two cameras (``--sections cameras``): ``predict_action`` at batch 1 and 10 DDIM steps with
   the front camera alone and with front + the Panda's wrist camera (mounted on ``panda_hand``,
   its extrinsics from FK at every frame), Vanilla and GeoProp, eager and after
   ``optimize_for_inference(compile_step=True)``, all interleaved: GeoProp's overhead over Vanilla
   per camera set (the target: at most 10% with two cameras on the compiled path).

Batches are synthetic but in the dataset's format (uint8 HWC images at the recorded size, qpos
(B, Th, 8) near the Panda's home pose so the EE is in view, valid, action (B, Ta, 8)), so data
loading is not measured; the camera is calib/panda_front.json resized to the recorded size.

    .venv/bin/python benchmarks/policy.py            # full run (~10 min on 2 cores)
    .venv/bin/python benchmarks/policy.py --quick    # fewer repeats and encoders (~2-3 min)
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import interleaved_median_seconds, print_table  # noqa: E402

from geoprop_fk.camera import Camera, CameraRig  # noqa: E402
from geoprop_fk.kinematics import RobotModel  # noqa: E402
from geoprop_fk.policy import DiffusionPolicy, PolicyConfig  # noqa: E402
from geoprop_fk.policy.ddim import DDIMUpdate  # noqa: E402

CALIB = Path(__file__).resolve().parent.parent / "calib" / "panda_front.json"
ALL_ENCODERS = ("no_proprio", "vanilla", "geoprop", "heatmap", "rc_pe", "vanilla_raw")
QUICK_ENCODERS = ("no_proprio", "vanilla", "geoprop")
Batch = dict[str, torch.Tensor]


# ---------------------------------------------------------------------------- set-up
def wrist_camera(recorded_size: int) -> Camera:
    """The Panda's wrist camera (robots/panda.yaml's ``tabletop.wrist_camera``) at ``recorded_size`` px."""
    from geoprop_fk.sim.scene import tabletop_layout

    spec = tabletop_layout("panda").wrist_camera
    camera = Camera.from_fovy(spec.fovy_deg, recorded_size, recorded_size, name="wrist")
    return camera.mounted(spec.link, spec.T_link_cam)


def build_policy(config: PolicyConfig, recorded_size: int, seed: int = 0) -> DiffusionPolicy:
    """A policy for images recorded at ``recorded_size`` px (square), joint actions of the Panda
    (with ``config.cameras = ("front", "wrist")``: the front camera and the wrist camera)."""
    torch.manual_seed(seed)
    camera: Camera | CameraRig = Camera.from_file(CALIB).for_policy_input(recorded_size).renamed("front")
    if config.cameras:
        camera = CameraRig([camera, wrist_camera(recorded_size)])
    policy = DiffusionPolicy(config, camera)
    robot = RobotModel.from_spec("panda")
    home = robot.home()
    policy.set_action_stats({"min": (home - 0.3).numpy(), "max": (home + 0.3).numpy()})
    return policy


def synthetic_batch(policy: DiffusionPolicy, batch: int, recorded_size: int, seed: int = 0) -> Batch:
    """A batch in DemoWindowDataset's format: images (B, To, H, W, 3) uint8, qpos (B, Th, J),
    valid (B, Th), action (B, Ta, J)."""
    gen = torch.Generator().manual_seed(seed)
    cfg = policy.config
    home = RobotModel.from_spec("panda").home()
    th = policy.state_frames
    images = {
        key: torch.randint(
            0, 256, (batch, cfg.obs_horizon, recorded_size, recorded_size, 3), generator=gen, dtype=torch.uint8
        )
        for key in policy.image_keys
    }
    return {
        **images,
        "qpos": (home + 0.05 * torch.randn(batch, th, home.numel(), generator=gen)).double(),
        "valid": torch.ones(batch, th, dtype=torch.bool),
        "action": (home + 0.1 * torch.randn(batch, cfg.action_horizon, home.numel(), generator=gen)).double(),
    }


def bf16_backbone(policy: DiffusionPolicy) -> None:
    """Run the encoder's backbone under bf16 autocast and hand float32 levels on (everything
    after the backbone - FK, projection, FiLM, fusion, sampling, UNet - stays float32)."""
    backbone = policy.encoder.backbone
    inner = backbone.forward

    def forward(images: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor]:
        with torch.autocast("cpu", dtype=torch.bfloat16):
            levels, pooled = inner(images)
        return [x.float() for x in levels], pooled.float()

    backbone.forward = forward  # type: ignore[method-assign]


def channels_last(policy: DiffusionPolicy) -> None:
    policy.encoder.backbone.to(memory_format=torch.channels_last)


@contextlib.contextmanager
def no_context() -> Iterator[None]:
    yield


def whole_step_bf16() -> contextlib.AbstractContextManager[Any]:
    return torch.autocast("cpu", dtype=torch.bfloat16)


class Trainer:
    """One policy, its Adam optimiser and a fixed batch; ``step()`` is one training step."""

    def __init__(
        self,
        policy: DiffusionPolicy,
        batch: Batch,
        context: Callable[[], contextlib.AbstractContextManager[Any]] = no_context,
        seed: int = 0,
    ) -> None:
        self.policy, self.batch, self.context = policy.train(), batch, context
        self.optimiser = torch.optim.Adam(policy.parameters(), lr=1e-4, betas=(0.95, 0.999), weight_decay=1e-6)
        self.generator = torch.Generator().manual_seed(seed)
        self.losses: list[float] = []

    def step(self) -> float:
        self.optimiser.zero_grad(set_to_none=True)
        with self.context():
            loss = self.policy.compute_loss(self.batch, generator=self.generator)
        loss.backward()
        self.optimiser.step()
        self.losses.append(float(loss.detach()))
        return self.losses[-1]


# ---------------------------------------------------------------------------- 1. throughput
def throughput(encoders: tuple[str, ...], config: Callable[..., PolicyConfig], size: int, batch: int, repeats: int):
    trainers = {}
    for name in encoders:
        policy = build_policy(config(encoder=name, action_dim=8, robot="panda"), size)
        trainers[name] = Trainer(policy, synthetic_batch(policy, batch, size))
    seconds = interleaved_median_seconds({n: t.step for n, t in trainers.items()}, repeats)
    base = seconds.get("vanilla", next(iter(seconds.values())))
    rows = []
    for name, s in seconds.items():
        params = sum(p.numel() for p in trainers[name].policy.parameters())
        rows.append([name, f"{params / 1e6:.2f}M", f"{s * 1e3:.0f}", f"{batch / s:.1f}", f"{s / base:.2f}"])
    return rows


# ---------------------------------------------------------------------------- 2. CPU variants
def variant_trainers(batch: Batch, size: int, encoder: str, compile_backbone: bool) -> dict[str, Trainer]:
    def fresh(setup: Callable[[DiffusionPolicy], None] | None = None, context=no_context) -> Trainer:
        policy = build_policy(
            PolicyConfig(encoder=encoder, action_dim=8, robot="panda"), size, seed=0
        )  # identical weights
        if setup is not None:
            setup(policy)
        return Trainer(policy, batch, context, seed=1)  # identical noise and crops

    trainers = {
        "float32": fresh(),
        "float32 + channels_last": fresh(channels_last),
        "bf16 autocast, whole step": fresh(context=whole_step_bf16),
        "bf16 autocast, backbone only": fresh(bf16_backbone),
        "bf16 backbone + channels_last": fresh(lambda p: (channels_last(p), bf16_backbone(p))),
    }
    if compile_backbone:
        trainers["torch.compile(backbone), float32"] = fresh(lambda p: p.encoder.backbone.compile())
    return trainers


def pixel_error(policy: DiffusionPolicy, batch: Batch) -> float:
    """Largest |uv_px(bf16 autocast of everything) - uv_px(float32)| of the projected EEs."""
    images, kwargs = policy.encoder_inputs(batch, train=False)
    with torch.no_grad():
        ref = policy.encoder(images, **kwargs).uv_px
        with torch.autocast("cpu", dtype=torch.bfloat16):
            low = policy.encoder(images, **kwargs).uv_px
    return float((low.float() - ref).abs().max())


def cpu_variants(
    size: int, batch_size: int, repeats: int, check_steps: int, compile_backbone: bool, encoder: str = "geoprop"
):
    probe = build_policy(PolicyConfig(encoder=encoder, action_dim=8, robot="panda"), size)
    batch = synthetic_batch(probe, batch_size, size)
    trainers = variant_trainers(batch, size, encoder, compile_backbone)
    compile_s = {}
    for name, trainer in trainers.items():  # first step: compilation (and warm-up) timed apart
        t0 = time.perf_counter()
        trainer.step()
        compile_s[name] = time.perf_counter() - t0
    for _ in range(check_steps - 1):  # the same batches through every variant: losses comparable
        for trainer in trainers.values():
            trainer.step()
    ref = list(trainers["float32"].losses)
    n_ref = len(ref)
    seconds = interleaved_median_seconds({n: t.step for n, t in trainers.items()}, repeats, warmup=0)
    base = seconds["float32"]
    rows = []
    for name, trainer in trainers.items():
        own = trainer.losses[:n_ref]
        finite = all(torch.isfinite(torch.tensor(trainer.losses)).tolist())
        rel = max(abs(a - b) / abs(b) for a, b in zip(own, ref, strict=True))
        rows.append(
            [
                name,
                f"{seconds[name] * 1e3:.0f}",
                f"{batch_size / seconds[name]:.1f}",
                f"{base / seconds[name]:.2f}x",
                f"{compile_s[name]:.1f}",
                "yes" if finite else "NO",
                f"{rel * 100:.2f}%",
            ]
        )
    return rows, pixel_error(probe, batch), n_ref


# ---------------------------------------------------------------------------- 3. latency
def with_threads(n: int, fn: Callable[[], object]) -> Callable[[], object]:
    """``fn`` run with ``n`` torch threads (set before each call, so thread counts interleave)."""

    def run() -> object:
        torch.set_num_threads(n)
        return fn()

    return run


def latency(size: int, repeats: int, steps_list: tuple[int, ...], threads_list: tuple[int, ...]):
    """Per inference path: ``eager`` (as trained), ``optimized``
    (``DiffusionPolicy.optimize_for_inference(compile_unet=True)``) and ``compiled step``
    (``optimize_for_inference(compile_step=True)``, 10 DDIM steps only: the chain's graph grows
    with the steps), Vanilla and GeoProp, each at every torch thread count of ``threads_list``, timed
    interleaved."""
    options = {"eager": None, "optimized": {"compile_unet": True}, "compiled step": {"compile_step": True}}
    policies = {}
    batches = {}
    for name in ("vanilla", "geoprop"):
        for path, option in options.items():
            policy = build_policy(PolicyConfig(encoder=name, action_dim=8, robot="panda"), size).eval()
            batches[name] = synthetic_batch(policy, 1, size)
            if option is not None:
                t0 = time.perf_counter()
                policy.optimize_for_inference(**option)
                policy.predict_action(batches[name])
                print(
                    f"{name}: optimize_for_inference({option}), first call {time.perf_counter() - t0:.1f} s", flush=True
                )
            policies[name, path] = policy
    rows = []
    for steps in steps_list:
        paths = [path for path in options if steps == 10 or path != "compiled step"]
        for policy in policies.values():
            policy.config.num_inference_steps = steps
        fns = {
            (*key, n): with_threads(n, lambda p=p, b=batches[key[0]]: p.predict_action(b))
            for key, p in policies.items()
            if key[1] in paths
            for n in threads_list
        }
        with torch.no_grad():
            res = interleaved_median_seconds(fns, repeats if steps <= 10 else max(3, repeats // 4), warmup=2)
        for n in threads_list:
            for path in paths:
                vanilla, geoprop = res["vanilla", path, n], res["geoprop", path, n]
                rows.append(
                    [
                        str(steps),
                        str(n),
                        path,
                        f"{vanilla * 1e3:.1f}",
                        f"{geoprop * 1e3:.1f}",
                        f"{(geoprop / vanilla - 1) * 100:+.1f}%",
                        f"{res['geoprop', 'eager', threads_list[0]] / geoprop:.2f}x",
                    ]
                )
    # where the time goes: the encoder (with preprocessing) and one UNet call as predict_action makes it
    parts = []
    torch.set_num_threads(threads_list[0])
    with torch.no_grad():
        for (name, path), policy in policies.items():
            if path == "compiled step":  # its UNet calls and updates are one graph: no parts to time
                continue
            policy.config.num_inference_steps = 10
            cond = policy.condition(batches[name], train=False)
            policy.sampler.set_timesteps(10)
            film = [f[5] for f in policy.unet.film_terms(policy.sampler.timesteps, cond)]
            x = torch.randn(1, policy.config.action_horizon, policy.config.action_dim)
            t = policy.sampler.timesteps[5]
            # the DDIM update predict_action makes on this path: diffusers' step, or DDIMUpdate when optimized
            update = DDIMUpdate(policy.sampler) if path == "optimized" else None
            res = interleaved_median_seconds(
                {
                    "encoder": lambda p=policy, b=batches[name]: p.condition(b, train=False),
                    "unet": lambda p=policy, f=film: p.unet(x, None, None, film=f),
                    "ddim step": (lambda u=update: u(5, x, x))
                    if update
                    else (lambda p=policy: p.sampler.step(x, t, x)),
                },
                repeats,
                warmup=3,
            )
            parts.append(
                [
                    name,
                    path,
                    f"{res['encoder'] * 1e3:.1f}",
                    f"{res['unet'] * 1e3:.2f}",
                    f"{res['ddim step'] * 1e3:.2f}",
                ]
            )
    return rows, parts


def camera_latency(size: int, repeats: int) -> list[list[str]]:
    """``predict_action`` (batch 1, 10 DDIM steps) with one and two cameras, Vanilla and GeoProp,
    eager and compiled step, timed interleaved; rows per (camera set, path)."""
    sets = {"front": None, "front + wrist": ("front", "wrist")}
    policies, batches = {}, {}
    for label, cameras in sets.items():
        for name in ("vanilla", "geoprop"):
            for path in ("eager", "compiled step"):
                config = PolicyConfig(encoder=name, action_dim=8, robot="panda", cameras=cameras)
                policy = build_policy(config, size).eval()
                batches[label, name] = synthetic_batch(policy, 1, size)
                if path == "compiled step":
                    t0 = time.perf_counter()
                    policy.optimize_for_inference(compile_step=True)
                    policy.predict_action(batches[label, name])
                    print(f"{name}, {label}: compile_step, first call {time.perf_counter() - t0:.1f} s", flush=True)
                policies[label, name, path] = policy
    fns = {key: (lambda p=p, b=batches[key[:2]]: p.predict_action(b)) for key, p in policies.items()}
    with torch.no_grad():
        res = interleaved_median_seconds(fns, repeats, warmup=2)
        # the compiled step acts as the eager policy of the same weights (same initial noise)
        noise = torch.randn(1, 16, 8, generator=torch.Generator().manual_seed(0))
        differs = {
            (label, name): float(
                (
                    policies[label, name, "compiled step"].predict_action(batches[label, name], noise=noise)
                    - policies[label, name, "eager"].predict_action(batches[label, name], noise=noise)
                )
                .abs()
                .max()
            )
            for label in sets
            for name in ("vanilla", "geoprop")
        }
    rows = []
    for label in sets:
        for path in ("eager", "compiled step"):
            vanilla, geoprop = res[label, "vanilla", path], res[label, "geoprop", path]
            diff = "" if path == "eager" else f"{max(differs[label, 'vanilla'], differs[label, 'geoprop']):.1e}"
            rows.append(
                [
                    label,
                    path,
                    f"{vanilla * 1e3:.1f}",
                    f"{geoprop * 1e3:.1f}",
                    f"{(geoprop / vanilla - 1) * 100:+.1f}%",
                    diff,
                ]
            )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer repeats and encoders (a smoke run)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    parser.add_argument("--batch", type=int, default=64, help="CPU-setting training batch (default 64)")
    parser.add_argument("--paper-batch", type=int, default=8, help="paper-setting training batch (default 8)")
    parser.add_argument("--skip-paper", action="store_true", help="leave out the 224 px paper setting")
    parser.add_argument(
        "--sections",
        nargs="+",
        choices=("throughput", "variants", "latency", "unet", "kernels", "cameras"),
        default=["throughput", "variants", "latency"],
        help="which parts to run (default: all)",
    )
    parser.add_argument("--repeats", type=int, default=None, help="timed repeats per candidate (default 5, quick 3)")
    parser.add_argument(
        "--latency-threads",
        type=int,
        nargs="+",
        default=None,
        help="torch thread counts that section 3 times side by side (default: --threads only)",
    )
    args = parser.parse_args()
    for n in [args.threads, *(args.latency_threads or [])]:
        if n < 1:
            parser.error(f"thread counts must be >= 1, got {n}")
    torch.set_num_threads(args.threads)
    quick = args.quick
    encoders = QUICK_ENCODERS if quick else ALL_ENCODERS
    t_start = time.perf_counter()
    print(
        f"torch {torch.__version__}, threads={torch.get_num_threads()}, synthetic batches in the dataset format",
        flush=True,
    )

    repeats = args.repeats or (3 if quick else 5)
    if "throughput" in args.sections:
        throughput_section(args, encoders, repeats)
    if "variants" in args.sections:
        variants_section(args, repeats, quick)
    if "latency" in args.sections:
        latency_section(quick, tuple(args.latency_threads or [args.threads]))
        torch.set_num_threads(args.threads)
    if "unet" in args.sections:
        unet_section(11 if quick else 21)
    if "kernels" in args.sections:
        kernels_section(51 if quick else 201)
    if "cameras" in args.sections:
        rows = camera_latency(96, 11 if quick else 31)
        print(
            f"\n6. One and two cameras, predict_action at batch 1, 10 DDIM steps, {args.threads} thread(s), ms (median)"
        )
        header = ["cameras", "inference path", "Vanilla ms", "GeoProp ms", "GeoProp overhead", "max |action - eager|"]
        print_table(header, rows)
    print(f"\ntotal {time.perf_counter() - t_start:.0f} s")


def throughput_section(args: argparse.Namespace, encoders: tuple[str, ...], repeats: int) -> None:
    rows = throughput(encoders, PolicyConfig.cpu, 96, args.batch, repeats)
    print(
        f"\n1a. Training step, CPU setting (84 px crops of 96, width-16 ResNet-18, UNet 64-128-256), batch {args.batch}"
    )
    print_table(["encoder", "policy params", "ms/step", "samples/s", "time vs vanilla"], rows)
    if not args.skip_paper:
        rows = throughput(QUICK_ENCODERS, PolicyConfig.paper, 256, args.paper_batch, max(2, repeats - 2))
        print(
            f"\n1b. Training step, paper setting (224 px crops of 256, ResNet-18, UNet 256-512-1024), "
            f"batch {args.paper_batch}"
        )
        print_table(["encoder", "policy params", "ms/step", "samples/s", "time vs vanilla"], rows)


def variants_section(args: argparse.Namespace, repeats: int, quick: bool) -> None:
    rows, px_err, n_check = cpu_variants(96, args.batch, repeats, 3 if quick else 5, not quick)
    print(f"\n2. CPU variants of the GeoProp training step (CPU setting, batch {args.batch})")
    print_table(
        [
            "variant",
            "ms/step",
            "samples/s",
            "speed-up",
            "first step s",
            "finite",
            f"max loss diff vs fp32 ({n_check} steps)",
        ],
        rows,
    )
    print(f"EE pixel error with the whole encoder under bf16 autocast (FK + projection in bf16): {px_err:.3f} px")


def latency_section(quick: bool, threads_list: tuple[int, ...]) -> None:
    rows, parts = latency(96, 11 if quick else 31, (10, 100), threads_list)
    print("\n3. Control-step latency, predict_action at batch 1 (CPU setting), ms (median)")
    print_table(
        [
            "DDIM steps",
            "threads",
            "inference path",
            "Vanilla ms",
            "GeoProp ms",
            "GeoProp overhead",
            f"GeoProp speed vs eager at {threads_list[0]} thread(s)",
        ],
        rows,
    )
    print(
        f"\nWhere the time goes (batch 1, {threads_list[0]} thread(s), ms): encoder incl. preprocessing, "
        "one UNet call, one DDIM update"
    )
    print_table(["encoder", "inference path", "encoder ms", "UNet ms/call", "DDIM step ms"], parts)


# ---------------------------------------------------------------------------- 4. UNet size and freezing
class UnetCall(torch.nn.Module):
    """``unet(x, film)`` as ``predict_action`` calls it, with tensors only (what a trace takes)."""

    def __init__(self, unet: torch.nn.Module) -> None:
        super().__init__()
        self.unet = unet

    def forward(self, x: torch.Tensor, film: list[torch.Tensor]) -> torch.Tensor:
        return self.unet(x, None, None, film=film)


class FrozenUnet(torch.nn.Module):
    """The policy's UNet traced at batch 1 and frozen for inference, called as ``predict_action``
    calls the UNet (``unet(x, None, None, film=...)``; ``film_terms`` stays the eager one's)."""

    def __init__(self, unet: torch.nn.Module, x: torch.Tensor, film: list[torch.Tensor]) -> None:
        super().__init__()
        self.eager = unet
        with torch.no_grad():
            traced = torch.jit.trace(UnetCall(unet).eval(), (x, film), check_trace=False)
            self.frozen = torch.jit.optimize_for_inference(torch.jit.freeze(traced))

    def film_terms(self, timesteps: torch.Tensor, cond: torch.Tensor) -> list[torch.Tensor]:
        return self.eager.film_terms(timesteps, cond)

    def forward(self, x: torch.Tensor, t: Any, cond: Any, film: list[torch.Tensor]) -> torch.Tensor:
        return self.frozen(x, film)


RUN_SUFFIXES = (" frozen", " compiled", " matmul", " matmul+compiled")


def unet_variants(repeats: int) -> list[list[str]]:
    shapes = [((64, 128, 256), 5), ((64, 128, 256), 3), ((32, 64, 128), 5), ((64, 128), 5)]
    fns: dict[str, Callable[[], object]] = {}  # predict_action of each UNet, eager, frozen (and compiled)
    params: dict[str, float] = {}
    diffs: dict[str, float] = {}  # max |frozen or compiled - eager| UNet output / max |eager|
    for down_dims, kernel in shapes:
        name = f"{'-'.join(map(str, down_dims))} k{kernel}"
        config = PolicyConfig(encoder="geoprop", action_dim=8, robot="panda", down_dims=down_dims, kernel_size=kernel)
        eager = build_policy(config, 96).eval()
        frozen = build_policy(config, 96).eval()  # same seed: the same weights
        batch = synthetic_batch(eager, 1, 96)
        shape = (1, config.action_horizon, config.action_dim)
        noise = torch.randn(shape, generator=torch.Generator().manual_seed(0))
        with torch.no_grad():
            cond = eager.condition(batch, train=False)
            eager.sampler.set_timesteps(config.num_inference_steps)
            film = eager.unet.film_terms(eager.sampler.timesteps, cond)
            frozen.unet = FrozenUnet(frozen.unet, torch.zeros(shape), [f[0] for f in film])
            # one UNet call on a random sample at another step (an untrained policy's actions saturate)
            step = [f[3] for f in film]
            eps = eager.unet(noise, None, None, film=step)
            diffs[name + " frozen"] = float(
                (frozen.unet(noise, None, None, film=step) - eps).abs().max() / eps.abs().max()
            )
        matmul = build_policy(config, 96).optimize_for_inference()
        with torch.no_grad():
            diffs[name + " matmul"] = float(
                (matmul.unet(noise, None, None, film=step) - eps).abs().max() / eps.abs().max()
            )
        runs = [(name, eager), (name + " frozen", frozen), (name + " matmul", matmul)]
        if (down_dims, kernel) == shapes[0]:  # the CPU setting's UNet, compiled by inductor
            for label, as_matmul in (("compiled", False), ("matmul+compiled", True)):
                compiled = build_policy(config, 96).eval()
                compiled.unet.convs_as_matmul(as_matmul)
                compiled.unet.forward = torch.compile(compiled.unet.forward, dynamic=False)
                t0 = time.perf_counter()
                with torch.no_grad():
                    out = compiled.unet(noise, None, None, film=step)
                print(
                    f"torch.compile of the {name} UNet ({label}): first call {time.perf_counter() - t0:.1f} s",
                    flush=True,
                )
                diffs[f"{name} {label}"] = float((out - eps).abs().max() / eps.abs().max())
                runs.append((f"{name} {label}", compiled))
        for label, policy in runs:
            fns[label] = lambda p=policy, b=batch, n=noise: p.predict_action(b, noise=n)
        params[name] = sum(p.numel() for p in eager.unet.parameters()) / 1e6
    with torch.no_grad():
        res = interleaved_median_seconds(fns, repeats, warmup=2)
    base = res["64-128-256 k5"]
    rows = []
    for name, seconds in res.items():
        shape, run = name.rsplit(" ", 1) if name.endswith(RUN_SUFFIXES) else (name, "eager")
        rows.append(
            [
                shape,
                run,
                f"{params[shape]:.2f}M",
                f"{seconds * 1e3:.1f}",
                f"{base / seconds:.2f}x",
                f"{diffs[name]:.1e}" if name in diffs else "-",
            ]
        )
    return rows


def unet_section(repeats: int) -> None:
    rows = unet_variants(repeats)
    print("\n4. GeoProp predict_action at batch 1, 10 DDIM steps, by UNet (down dims, kernel), ms (median)")
    print_table(
        [
            "UNet",
            "run",
            "UNet params",
            "ms",
            "speed vs CPU setting eager",
            "max |run - eager| UNet output / max |eager|",
        ],
        rows,
    )


# ---------------------------------------------------------------------------- 5. kernels
def kernel_row(operator: str, batch: int, res: dict[str, float], error: float) -> list[str]:
    """One row of section 5: the operator, batch, both medians (us), the speed-up and the largest difference."""
    return [
        operator,
        str(batch),
        f"{res['torch'] * 1e6:.0f}",
        f"{res['ours'] * 1e6:.0f}",
        f"{res['torch'] / res['ours']:.2f}x",
        f"{error:.1e}",
    ]


def kernel_rows(repeats: int) -> list[list[str]]:
    from geoprop_fk.nn.backbones import ChannelsLastMaxPool2d
    from geoprop_fk.policy.unet1d import TemporalConv1d, TemporalConvTranspose1d

    policy = build_policy(PolicyConfig(encoder="geoprop", action_dim=8, robot="panda"), 96).eval()
    unet, horizon = policy.unet, policy.config.action_horizon
    # every distinct (conv, input length) of one UNet call, found by running it once
    Conv = TemporalConv1d | TemporalConvTranspose1d
    seen: dict[tuple[str, int, int, int, int, int], Conv] = {}

    def record(conv: Conv, args: tuple[torch.Tensor, ...]) -> None:  # a pre-hook that returns None
        kind = "ConvTranspose1d" if isinstance(conv, TemporalConvTranspose1d) else "Conv1d"
        key = (kind, conv.in_channels, conv.out_channels, conv.kernel_size[0], conv.stride[0], args[0].shape[-1])
        seen.setdefault(key, conv)

    hooks = [m.register_forward_pre_hook(record) for m in unet.modules() if isinstance(m, Conv)]
    with torch.no_grad():
        unet(
            torch.zeros(1, horizon, 8), torch.tensor([5]), policy.condition(synthetic_batch(policy, 1, 96), train=False)
        )
    for h in hooks:
        h.remove()
    rows = []
    with torch.no_grad():
        for (kind, c_in, c_out, k, stride, length), conv in sorted(seen.items(), key=lambda kv: (kv[0][5], kv[0][0])):
            for batch in (1, 2):
                x = torch.randn(batch, c_in, length)

                def run(conv: Conv = conv, x: torch.Tensor = x, as_matmul: bool = False) -> torch.Tensor:
                    conv.as_matmul = as_matmul
                    return conv(x)

                res = interleaved_median_seconds(
                    {"torch": lambda r=run: r(), "ours": lambda r=run: r(as_matmul=True)}, repeats, warmup=5
                )
                error = float((run(as_matmul=True) - run()).abs().max())
                rows.append(kernel_row(f"{kind} {c_in}->{c_out} k{k} s{stride}, T={length}", batch, res, error))
        pool = ChannelsLastMaxPool2d(3, 2, 1)
        crop, width = policy.config.crop_size[0], policy.config.backbone_width
        for batch in (2, 128):  # batch 1 x 2 frames; the training batch 64 x 2 frames
            x = torch.relu(torch.randn(batch, width, crop // 2, crop // 2))

            def run_pool(x: torch.Tensor = x, channels_last: bool = False) -> torch.Tensor:
                pool.channels_last = channels_last
                return pool(x)

            res = interleaved_median_seconds(
                {"torch": lambda r=run_pool: r(), "ours": lambda r=run_pool: r(channels_last=True)},
                max(5, repeats // 10) if batch > 2 else repeats,
                warmup=3,
            )
            error = float((run_pool(channels_last=True) - run_pool()).abs().max())
            rows.append(kernel_row(f"MaxPool2d 3/2 on {tuple(x.shape[1:])}", batch, res, error))
        sampler = policy.sampler
        sampler.set_timesteps(policy.config.num_inference_steps)
        update, k, t = DDIMUpdate(sampler), 5, sampler.timesteps[5]
        x, out = torch.randn(1, horizon, 8), torch.randn(1, horizon, 8)
        res = interleaved_median_seconds(
            {"torch": lambda: sampler.step(out, t, x).prev_sample, "ours": lambda: update(k, out, x)}, repeats, warmup=5
        )
        error = float((update(k, out, x) - sampler.step(out, t, x).prev_sample).abs().max())
        rows.append(kernel_row(f"DDIM step on {tuple(x.shape[1:])} (diffusers' DDIMScheduler.step)", 1, res, error))
    return rows


def kernels_section(repeats: int) -> None:
    rows = kernel_rows(repeats)
    print("\n5. Kernels: PyTorch's against optimize_for_inference's (CPU setting shapes), us (median)")
    print_table(
        ["operator, input (C, T or C, H, W)", "batch", "torch us", "ours us", "speed-up", "max |ours - torch|"], rows
    )


if __name__ == "__main__":
    main()
