"""Our VectorRetargeter and dex-retargeting's vector optimizer on the same objective, interleaved. Prints JSON.

Not a test and not a dependency of the package: dex-retargeting (NLopt SLSQP on pinocchio kinematics) runs
in its OWN virtual environment as a worker process (this same file with ``--worker``), fed over a pipe.
Create that environment once (the versions we ran with are pinned in tools/requirements-dex-retargeting.txt:
dex_retargeting 0.5.0, pin 4.1.0, nlopt 2.11.0, numpy 2.4.6, torch 2.13.0+cpu, Python 3.11.7)::

    python3.11 -m venv ~/.cache/admitdiff/venv-dexretarget
    ~/.cache/admitdiff/venv-dexretarget/bin/pip install torch --index-url https://download.pytorch.org/whl/cpu
    ~/.cache/admitdiff/venv-dexretarget/bin/pip install -r tools/requirements-dex-retargeting.txt

(torch is a dependency of dex-retargeting, for its loss; any build >= 2.0 works.) Then, in the project venv::

    python tools/bench_retarget_dex.py [--input human|robot|both] [--frames 600] [--block 10] [--seed 0]

Same objective: the same input streams (``admitdiff.teleop.retarget_eval``), the SAME target vectors (ours,
computed once from the landmarks, palm frame, unscaled; dex-retargeting scales them by ``scaling`` = our
alpha), the same robot model and points (the project's LEAP MJCF with our fingertip and wrist points, built
by pinocchio's MJCF parser; checked to match our kinematics to 0.1 um before the run), the same joint limits
(dex's 1e-3 rad limit widening set to 0), its low-pass filter off, its initial pose our open hand. Its
cost is mean_i huber(d_i) + norm_delta ||q - q_prev||^2 (d_i the vector distances); with huber_delta h
larger than every distance the streams produce (the run reports the largest) this is ours,
sum_i d_i^2 + beta ||q - q_prev||^2, divided by 2 N h, when norm_delta = beta / (2 N h).

Interleaving: frames go in blocks of ``--block``; each block is solved by both (alternating who goes first),
each timing its own ``retarget`` call per frame with perf_counter, so machine load hits both alike. Ours is
timed on landmarks -> joints (it also builds the vectors); dex on vectors -> joints.

A user who wants dex-retargeting's stock LEAP config instead needs the LEAP URDF of the public dex-urdf
repository (robots/hands/leap_hand/leap_hand_right.urdf, see docs/teleop.md); this tool does not need it.
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

DEX_VENV = Path.home() / ".cache" / "admitdiff" / "venv-dexretarget"


# ---- framing: a JSON header line, then the raw float64 payload (no pickle: numpy 1.x here, 2.x there) -----
def send(stream, header: dict, array: np.ndarray | None = None) -> None:
    data = b"" if array is None else np.ascontiguousarray(array, dtype="<f8").tobytes()
    header = dict(header, nbytes=len(data), shape=None if array is None else list(array.shape))
    line = json.dumps(header).encode()
    stream.write(struct.pack("<I", len(line)) + line + data)
    stream.flush()


def recv(stream) -> tuple[dict, np.ndarray | None]:
    raw = stream.read(4)
    if len(raw) < 4:
        raise EOFError("peer closed the pipe")
    header = json.loads(stream.read(struct.unpack("<I", raw)[0]))
    data = stream.read(header["nbytes"]) if header["nbytes"] else b""
    arr = np.frombuffer(data, dtype="<f8").reshape(header["shape"]) if header["shape"] is not None else None
    return header, arr


# ---- worker (dex-retargeting's venv: numpy, pinocchio, dex_retargeting only) --------------------------------
def worker() -> None:
    inp, out = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr                        # nothing but frames on the pipe
    cfg, _ = recv(inp)
    from importlib.metadata import version

    import nlopt
    import pinocchio as pin
    from dex_retargeting.optimizer import VectorOptimizer
    from dex_retargeting.robot_wrapper import RobotWrapper
    from dex_retargeting.seq_retarget import SeqRetargeting

    robot = RobotWrapper.__new__(RobotWrapper)     # RobotWrapper reads URDF only; same fields from the MJCF
    robot.model = pin.buildModelFromMJCF(cfg["mjcf"])
    robot.data = robot.model.createData()
    robot.q0 = pin.neutral(robot.model)
    n = len(cfg["vectors"])
    opt = VectorOptimizer(robot, cfg["joints"], [a for a, _ in cfg["vectors"]], [b for _, b in cfg["vectors"]],
                          np.zeros((2, n), dtype=int), huber_delta=cfg["huber_delta"],
                          norm_delta=cfg["norm_delta"], scaling=cfg["alpha"])
    seq = SeqRetargeting(opt, has_joint_limits=True, lp_filter=None)
    opt.set_joint_limit(seq.joint_limits, epsilon=0.0)
    seq.last_qpos = np.clip(np.asarray(cfg["q0"]), seq.joint_limits[:, 0], seq.joint_limits[:, 1]).astype(np.float32)
    ids = [robot.get_link_index(p) for p in cfg["points"]]
    send(out, {"ready": True, "limits": seq.joint_limits.tolist(), "joints": seq.joint_names,
               "versions": {"dex_retargeting": version("dex_retargeting"), "pin": pin.__version__,
                            "nlopt": nlopt.__version__, "numpy": np.__version__, "python": sys.version.split()[0]}})
    while True:
        msg, arr = recv(inp)
        if msg["cmd"] == "quit":
            return
        if msg["cmd"] == "fk":                    # point positions for the model check
            pts = []
            for q in arr:
                robot.compute_forward_kinematics(q)
                pts.append([robot.get_link_pose(i)[:3, 3] for i in ids])
            send(out, {"ok": True}, np.asarray(pts))
        elif msg["cmd"] == "block":               # arr (n, N, 3): unscaled vectors, palm frame
            qs, ts, ev = [], [], []
            for ref in arr:
                t0 = time.perf_counter()
                qs.append(seq.retarget(ref))
                ts.append(time.perf_counter() - t0)
                ev.append(opt.opt.get_numevals())        # objective + gradient evaluations of this frame
            send(out, {"ok": True}, np.concatenate((np.asarray(qs, dtype=float), np.asarray(ts)[:, None],
                                                    np.asarray(ev, dtype=float)[:, None]), axis=1))


# ---- main (project venv) ----------------------------------------------------------------------------------
def pinocchio_mjcf(leap_xml, points) -> str:
    """Our kinematics MJCF with every scored point as a massless child BODY (dex-retargeting looks links up
    as pinocchio BODY frames; pinocchio makes MJCF sites OP_FRAMEs, and drops sites on the root body)."""
    import mujoco

    from admitdiff.teleop.retarget import POINT_LANDMARKS, leap_kinematics_mjcf
    spec = mujoco.MjSpec.from_string(leap_kinematics_mjcf(leap_xml))
    sites = {s.name: s for s in spec.sites}
    for p in points:
        frame = POINT_LANDMARKS[p][0]
        if frame in sites:
            s = sites[frame]
            parent = s.parent
            parent.add_body(name=p, pos=list(s.pos))
            spec.delete(s)
        else:                                      # a joint point: the origin of its body
            spec.body(frame).add_body(name=p, pos=[0.0, 0.0, 0.0])
    return spec.to_xml()


class DexWorker:
    """The dex-retargeting process: ``block(vectors)`` -> (q (n, 16), seconds (n,), evaluations (n,))."""

    def __init__(self, python: str, cfg: dict):
        self.p = subprocess.Popen([python, str(Path(__file__).resolve()), "--worker"], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, env=dict(os.environ, OMP_NUM_THREADS="1"))
        send(self.p.stdin, cfg)
        self.info, _ = recv(self.p.stdout)

    def fk(self, q: np.ndarray) -> np.ndarray:
        send(self.p.stdin, {"cmd": "fk"}, q)
        return recv(self.p.stdout)[1]

    def block(self, vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(n, N, 3) vectors -> q (n, 16), seconds (n,), objective evaluations (n,)."""
        send(self.p.stdin, {"cmd": "block"}, vectors)
        a = recv(self.p.stdout)[1]
        return a[:, :-2], a[:, -2], a[:, -1]

    def close(self) -> None:
        send(self.p.stdin, {"cmd": "quit"})
        self.p.wait(timeout=30)


def _timed(rt, frames) -> tuple[list, list, list]:
    """Retarget frames one by one: ([q (1, 16)], [seconds], [LM iterations])."""
    qs, ts, work = [], [], []
    for lm in frames:
        t0 = time.perf_counter()
        res = rt.retarget(lm)
        ts.append(time.perf_counter() - t0)
        qs.append(res.q.numpy()[None])
        work.append(res.work)
    return qs, ts, work


def _side(q, t, first, work, case, rt, vec) -> dict:
    """Latency, work per frame (ours: LM iterations; dex: NLopt evaluations) and accuracy of one side."""
    from admitdiff.teleop.retarget_eval import evaluate, percentiles_ms
    qs = np.concatenate(q)
    acc = evaluate(qs, case, rt.kin, beta=rt.config.beta, targets=case.alpha * vec,
                   robot_vectors=lambda x: rt.robot_vectors(x).numpy())
    t, first, work = np.asarray(t[1:]), np.asarray(first[1:]), np.asarray(work[1:])   # cold first frame apart
    lat = percentiles_ms(t)
    w50, w90 = np.percentile(work, 50), np.percentile(work, 90)
    return {**{f"latency_ms_{k}": v for k, v in lat.items()}, "p90_over_p50": round(lat["p90"] / lat["p50"], 3),
            "work_p50": float(w50), "work_p90": float(w90), "work_p90_over_p50": round(float(w90 / w50), 3),
            # the first frame of a block follows the other process's block: caches are cold
            "p90_over_p50_without_block_starts": round(float(np.percentile(t[~first], 90)
                                                             / np.percentile(t[~first], 50)), 3),
            **{k: round(v, 4) if isinstance(v, float) else v for k, v in acc.items()},
            "max_vector_distance_mm": round(1e3 * float(np.linalg.norm(
                rt.robot_vectors(qs).numpy() - case.alpha * vec, axis=-1).max()), 2)}


def compare(case, rt_config, dex: DexWorker, block: int) -> dict:
    """Stream one case through both, interleaved block by block; accuracy and latency for each + ratios.
    A third, constant-work timing (one frame retargeted again and again by a separate retargeter, 10 per
    block) gives the machine's own p90/p50 at this time scale: the noise floor of the tail ratio."""
    from admitdiff.teleop.retarget import VectorRetargeter
    rt_config.alpha = case.alpha
    rt, ref = VectorRetargeter(rt_config), VectorRetargeter(rt_config)
    rt.reset()
    ref.reset()
    ref.retarget(case.landmarks[0])
    vec = rt.human_vectors(case.landmarks)[0].numpy()                # (T, N, 3) the same vectors for both
    q = {"ours": [], "dex": []}
    t = {"ours": [], "dex": [], "floor": []}
    first = {"ours": [], "dex": []}
    work = {"ours": [], "dex": []}
    for k, s in enumerate(range(0, len(vec), block)):
        for who in (("ours", "dex") if k % 2 == 0 else ("dex", "ours")):
            if who == "dex":
                qd, td, ed = dex.block(vec[s:s + block])
                q["dex"].append(qd)
                t["dex"] += list(td)
                work["dex"] += list(ed)
            else:
                qo, to, wo = _timed(rt, case.landmarks[s:s + block])
                q["ours"] += qo
                t["ours"] += to
                work["ours"] += wo
                t["floor"] += _timed(ref, case.landmarks[:1].repeat(10, axis=0))[1]
            first[who] += [True] + [False] * (len(vec[s:s + block]) - 1)
    out = {who: _side(q[who], t[who], first[who], work[who], case, rt, vec) for who in ("ours", "dex")}
    out["ours"].update(latency_ms_cold_first_frame=round(1e3 * t["ours"][0], 3),
                       restarts_tried=rt.escape_tries, restarts_accepted=rt.escapes)
    floor = np.asarray(t["floor"])
    out["noise_floor_p90_over_p50"] = round(float(np.percentile(floor, 90) / np.percentile(floor, 50)), 3)
    o, d = out["ours"], out["dex"]
    out["ratios"] = {"p50_ours_over_dex": round(o["latency_ms_p50"] / d["latency_ms_p50"], 4),
                     "p90_ours_over_dex": round(o["latency_ms_p90"] / d["latency_ms_p90"], 4),
                     "fingertip_error_ours_minus_dex_mm": round(o["fingertip_error_mm"] - d["fingertip_error_mm"], 4),
                     "objective_ours_over_dex": round(o["objective_mm2"] / d["objective_mm2"], 4)}
    out["targets_met"] = {"p50_le_half_dex": o["latency_ms_p50"] <= 0.5 * d["latency_ms_p50"],
                          "p90_le_1.5x_our_p50": o["latency_ms_p90"] <= 1.5 * o["latency_ms_p50"],
                          "fingertip_error_le_dex": o["fingertip_error_mm"] <= d["fingertip_error_mm"]}
    return {"input": case.name, "frames": len(vec), "alpha": round(case.alpha, 4), **out}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--input", choices=("human", "robot", "both"), default="both")
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--block", type=int, default=30, help="frames per interleaved block (30 = 1 s of stream)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--huber-delta", type=float, default=0.1, help="m; above every vector distance (reported)")
    ap.add_argument("--dex-python", default=str(DEX_VENV / "bin" / "python"))
    args = ap.parse_args()
    if args.worker:
        return worker()
    run(args)


def run(args) -> None:
    import torch
    torch.set_num_threads(1)
    from admitdiff.sim.assets import ensure_assets
    from admitdiff.teleop.retarget import LeapHandKinematics, RetargetConfig
    from admitdiff.teleop.retarget_eval import human_case, robot_case
    if not Path(args.dex_python).exists():
        sys.exit(f"no dex-retargeting environment at {args.dex_python}: see this file's docstring to create it")
    cfg = RetargetConfig()
    leap_xml = ensure_assets(quiet=True).leap_xml
    kin = LeapHandKinematics(leap_xml, points=cfg.points)
    mjcf = Path(os.environ.get("TMPDIR", "/tmp")) / f"admitdiff_leap_pinocchio_{os.getpid()}.xml"
    mjcf.write_text(pinocchio_mjcf(leap_xml, cfg.points))
    cases = []
    if args.input in ("human", "both"):
        cases.append(human_case(kin, frames=args.frames, seed=args.seed))
    if args.input in ("robot", "both"):
        cases.append(robot_case(kin, frames=args.frames, seed=args.seed))
    rows, load0 = [], os.getloadavg()
    for case in cases:                                 # one worker per case: its scaling is fixed at setup
        n = len(cfg.vectors)
        dcfg = {"mjcf": str(mjcf), "joints": list(kin.joint_names), "vectors": [list(v) for v in cfg.vectors],
                "points": list(cfg.points), "alpha": case.alpha, "huber_delta": args.huber_delta,
                "norm_delta": cfg.beta / (2 * n * args.huber_delta), "q0": [0.0] * len(kin.joint_names)}
        dex = DexWorker(args.dex_python, dcfg)
        try:
            fk_diff = check_same_model(dex, kin, cfg.points)
            rows.append(compare(case, RetargetConfig(), dex, args.block))
            rows[-1]["model_point_difference_m"] = fk_diff
        finally:
            dex.close()
    mjcf.unlink(missing_ok=True)
    print(json.dumps({"rows": rows, "block": args.block, "huber_delta_m": args.huber_delta,
                      "norm_delta": cfg.beta / (2 * len(cfg.vectors) * args.huber_delta), "beta": cfg.beta,
                      "vectors": [list(v) for v in cfg.vectors], "dex_env": dex.info["versions"],
                      "loadavg_1m_before_after": [round(load0[0], 2), round(os.getloadavg()[0], 2)],
                      "cpu_count": os.cpu_count(), "torch": torch.__version__}, indent=1))


def check_same_model(dex: DexWorker, kin, points) -> None:
    """Refuse to compare unless pinocchio's model gives our points (to 0.1 um, the tolerance of our own FK
    against MuJoCo) and our joint limits exactly; returns the largest point difference, m."""
    import torch
    if list(dex.info["joints"]) != list(kin.joint_names):
        raise RuntimeError(f"dex joint order {dex.info['joints']} != ours {list(kin.joint_names)}")
    lim = np.asarray(dex.info["limits"])
    if not np.allclose(lim, np.stack((kin.lower.numpy(), kin.upper.numpy()), -1), atol=1e-12):
        raise RuntimeError("dex joint limits differ from ours")
    q = kin.random_q(8, torch.Generator().manual_seed(0)).numpy()
    k = LeapPoints(kin, points)
    err = np.abs(dex.fk(q) - k(q)).max()
    if not err < 1e-7:
        raise RuntimeError(f"pinocchio's LEAP model differs from ours by {err:.2e} m")
    return float(err)


def LeapPoints(kin, points):
    from admitdiff.teleop.retarget import LeapHandKinematics
    k = LeapHandKinematics.__new__(LeapHandKinematics)
    k.__dict__.update(kin.__dict__)
    k.set_points(tuple(points))
    return lambda q: k.points(q).numpy()


if __name__ == "__main__":
    main()
