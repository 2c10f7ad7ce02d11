"""EE forward kinematics, microseconds per sample, side by side in one run.

Compares geoprop-fk's RobotModel (eager, and torch.compile'd) with pytorch-kinematics (eager),
pinocchio (Python loop over the batch) and MuJoCo mj_kinematics (Python loop), on the Panda,
float32, at batch 1, 64, 4096, 65536; forward and forward+backward (torch only).
Ratios are geoprop / pinocchio per sample (<= 1.0 means at least as fast).

    .venv/bin/python benchmarks/fk.py [--no-compile] [--threads 2]
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import median_seconds, print_table, repeats_for  # noqa: E402

from geoprop_fk.kinematics import RobotModel  # noqa: E402

BATCHES = [1, 64, 4096, 65536]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--no-compile", action="store_true")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--loop-cap", type=int, default=4096, help="max batch timed in Python loops")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    logging.getLogger("torch").setLevel(logging.ERROR)

    model = RobotModel.from_spec("panda")
    urdf_path = str(model.spec.description_path)
    ee = model.ee_links[0]

    import pytorch_kinematics as pk
    from pytorch_kinematics.urdf_parser_py.xml_reflection import core as pk_xml

    pk_xml.on_error = lambda *_: None  # silence its 'Unknown attribute' spam
    chain = pk.build_serial_chain_from_urdf(model.spec.description_path.read_bytes(), ee)
    pk_names = chain.get_joint_parameter_names()
    pk_cols = [model.joint_names.index(n) for n in pk_names]

    import pinocchio as pin

    pin_model = pin.buildModelFromUrdf(urdf_path)
    pin_data = pin_model.createData()
    pin_frame = pin_model.getFrameId(ee)
    pin_cols = [
        model.joint_names.index(pin_model.names[j]) if pin_model.names[j] in model.joint_names else None
        for j in range(1, pin_model.njoints)
    ]

    import mujoco

    from geoprop_fk.sim.urdf_import import load_urdf_in_mujoco

    mj_model = load_urdf_in_mujoco(urdf_path)
    mj_data = mujoco.MjData(mj_model)
    mj_adr = [int(mj_model.joint(n).qposadr[0]) for n in model.joint_names]
    mj_body = mj_model.body(ee).id

    compiled = None
    compile_s = float("nan")
    if not args.no_compile:
        compiled = torch.compile(model.base_to_ee, dynamic=True, fullgraph=True)
        t0 = time.perf_counter()
        for b in (1, 64, 4096):
            compiled(torch.zeros(b, model.num_joints))
        compile_s = time.perf_counter() - t0

    rows = []
    for batch in BATCHES:
        q = model.sample_configurations(batch, torch.Generator().manual_seed(batch))
        q_np = q.double().numpy()
        reps, inner = repeats_for(batch)
        res: dict[str, float] = {}
        res["geoprop"] = median_seconds(lambda: model(q).matrix, reps, inner=inner)
        if compiled is not None:
            res["geoprop_compiled"] = median_seconds(lambda: compiled(model.check_q(q)), reps, inner=inner)
        q_pk = q[:, pk_cols].contiguous()
        res["pk"] = median_seconds(lambda: chain.forward_kinematics(q_pk).get_matrix(), reps, inner=inner)

        def fwd_bwd(fn, qq=q):  # noqa: ANN001, ANN202
            x = qq.clone().requires_grad_(True)
            fn(x).sum().backward()

        res["geoprop_bwd"] = median_seconds(lambda: fwd_bwd(lambda x: model(x).position), reps, inner=inner)
        if compiled is not None:
            res["geoprop_compiled_bwd"] = median_seconds(
                lambda: fwd_bwd(lambda x: compiled(x)[..., :3, 3]), reps, inner=inner
            )
        res["pk_bwd"] = median_seconds(
            lambda: fwd_bwd(lambda x: chain.forward_kinematics(x).get_matrix()[:, :3, 3], q_pk),
            reps,
            inner=inner,
        )

        loop_n = min(batch, args.loop_cap)
        q_pin = np.zeros((loop_n, pin_model.nq))
        for j, col in enumerate(pin_cols):
            if col is not None:
                q_pin[:, pin_model.idx_qs[j + 1]] = q_np[:loop_n, col]

        def pin_loop() -> None:
            for qi in q_pin:
                pin.forwardKinematics(pin_model, pin_data, qi)
                pin.updateFramePlacement(pin_model, pin_data, pin_frame)

        def mj_loop() -> None:
            for qi in q_np[:loop_n]:
                mj_data.qpos[mj_adr] = qi
                mujoco.mj_kinematics(mj_model, mj_data)
                mj_data.xpos[mj_body]  # noqa: B018

        res["pinocchio"] = median_seconds(pin_loop, 5, warmup=1) * batch / loop_n
        res["mujoco"] = median_seconds(mj_loop, 5, warmup=1) * batch / loop_n

        def us(key: str) -> str:
            return f"{res[key] / batch * 1e6:.2f}" if key in res else "-"

        ratio = res["geoprop"] / res["pinocchio"]
        ratio_c = res.get("geoprop_compiled", float("nan")) / res["pinocchio"]
        rows.append(
            [
                str(batch),
                us("geoprop"),
                us("geoprop_compiled"),
                us("pk"),
                us("pinocchio"),
                us("mujoco"),
                f"{ratio:.2f}",
                f"{ratio_c:.2f}",
                us("geoprop_bwd"),
                us("geoprop_compiled_bwd"),
                us("pk_bwd"),
            ]
        )
    print(f"Panda EE FK, float32, torch threads={args.threads}, us/sample (median); compile time {compile_s:.1f} s")
    print("pinocchio/MuJoCo loop over at most", args.loop_cap, "samples, scaled per sample")
    print_table(
        [
            "batch",
            "geoprop fwd",
            "geoprop compiled fwd",
            "pytorch-kinematics fwd",
            "pinocchio loop",
            "mujoco loop",
            "geoprop/pin",
            "compiled/pin",
            "geoprop fwd+bwd",
            "compiled fwd+bwd",
            "pk fwd+bwd",
        ],
        rows,
    )


if __name__ == "__main__":
    main()
