"""Benchmarks, run as commands (never as timed tests).

``python -m cabra_models.bench teacher``
    one teacher training iteration (batch 32, the longest trials, 385 steps), fused closed loop
    against the plain-torch reference, split into plant, network and optimizer, and the network
    into the fused loop's own work and the teacher's code around it.

``python -m cabra_models.bench plant``
    motornet 0.3.0 against our arm on the same work in one run: batch 32, 200 steps of random
    excitations, forward + backward of a hand loss, 2 threads; prints both times and the ratio,
    for our fused rollout and our per-step closed-loop path, and the forward-only rollout time.
    motornet (GPL-3.0, never a dependency of the library) comes with the ``bench`` and ``test``
    extras (``pip install -e .[bench]``); without it the plant benchmark says so and times ours alone.

``python -m cabra_models.bench student``
    one student training iteration (encoder, closed-loop decoder, losses, backward, Adam step) at
    the paper's size (H=256, K=10, batch 32, L=300: delay 50), on synthetic demonstrations;
    ``--no-adapters`` times the decoder without the adapter bank (the LSTM + arm floor).

``python -m cabra_models.bench adapters``
    one decoder step of the adapter bank (two slots, batch 32, H=256, K=10, five codes per slot:
    the phase mask) in three layouts, equal to 1e-5: one product per code block (the fused
    decoder's, in numpy's BLAS), both slots' blocks merged (the same), and one padded torch
    ``bmm`` over the codes; microseconds per step, the multiply-adds each does (padding included)
    and the adapter weights a step reads.

``python -m cabra_models.bench ops``
    torch against numpy on what the fused loops hand to numpy (:mod:`cabra_models.networks._kernels.numpy_ops`):
    tanh at the decoder step's and the code gradient's shapes, and products of a few rows.

``python -m cabra_models.bench sweep``
    two student-iteration jobs side by side (one thread each, the way a sweep trains two students on
    a 2-core machine): as two plain processes, on a dask LocalCluster with dask's default worker
    settings, and on the sweep's own cluster (:data:`cabra_models.training.sweep.WORKER_CONFIG`); prints
    seconds per iteration and each engine's slowdown against plain processes.

The cores must be idle: a benchmark timed beside a training run is meaningless.
"""
from __future__ import annotations

import argparse
import functools
import inspect
import os
import statistics
import time

import numpy as np
import torch

from cabra_models.plant.arm import START_POSTURE, STATE_LAYOUT, Arm
from cabra_models.runtime import seeded, torch_settings

#: the throughput goals, checked by each benchmark's report: (what, bound, unit). They
#: were set from timings on a 2-core machine with bfloat16 matrix units, where the student's
#: after-the-loop gradient products run in bfloat16; without them (see :func:`machine`) the same
#: code is about twice as slow, so read a miss there against the same machine's earlier timings.
GOALS = {
    "plant": ("per-step closed loop, fwd+bwd, vs motornet", 50.0, "x faster, at least"),
    "teacher": ("teacher iteration, fused, 385 steps, 1 thread", 0.100, "s, at most"),
    "student": ("student iteration, fused, paper's size", 0.500, "s, at most"),
}


def machine() -> str:
    """One line on what the timings ran on: CPU model, cores, bfloat16 matmul support, load."""
    import platform

    from cabra_models.networks._kernels.student_decoder import bf16_matmul_supported

    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            model = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), model)
    except OSError:
        pass
    return (f"machine: {model}, {os.cpu_count()} cores, bfloat16 matmul "
            f"{'native' if bf16_matmul_supported() else 'not native'}, float32 matmul {matmul_rate():.0f} GMAC/s "
            f"at one thread, a page fault {page_fault_cost() * 1e6:.1f} us, load average {os.getloadavg()[0]:.2f}, "
            f"torch {torch.__version__}")


def page_fault_cost(mib: int = 16, repeats: int = 5) -> float:
    """Seconds to fault in one fresh 4 KiB page (an anonymous mapping touched page by page, best of
    ``repeats``): what each page of fresh memory a training iteration allocates costs it, beside
    :func:`_page_faults`' count. A few tenths of a microsecond on bare metal, more on a VM."""
    import mmap

    size, pages = mib << 20, (mib << 20) // 4096

    def touch():
        m = mmap.mmap(-1, size)
        view = memoryview(m)
        view[::4096] = b"\1" * pages
        view.release()
        m.close()

    return _best_of(touch, repeats)[0] / pages


@functools.cache  # one reading per process, so the machine line and the floors quote the same rate
def matmul_rate(m: int = 9600, k: int = 256, n: int = 1024, repeats: int = 5) -> float:
    """float32 GMAC per second of one (m, k) @ (k, n) product at one thread (the student's
    after-the-loop shape: all B L rows at once), best of ``repeats``: the machine's arithmetic
    floor against which an iteration's time can be read. Measured once per process."""
    with torch_settings(threads=1):
        a, b = torch.randn(m, k), torch.randn(k, n)
        best = _best_of(lambda: a @ b, repeats)[0]
    return m * k * n / best / 1e9


def _goal_line(name: str, value: float) -> str:
    what, bound, unit = GOALS[name]
    met = value >= bound if unit.startswith("x") else value <= bound
    shown = f"{value:.1f}x" if unit.startswith("x") else f"{value:.3f} s"
    return f"  goal: {what} {bound:g} {unit}: {shown}, {'met' if met else 'not met'}"


def _confined(flush_denormal: bool | None = None):
    """Run a benchmark under its ``threads`` argument (and denormal flushing), restored afterwards."""
    def wrap(fn):
        @functools.wraps(fn)
        def run(*args, **kwargs):
            bound = inspect.signature(fn).bind(*args, **kwargs)
            bound.apply_defaults()
            with torch_settings(threads=bound.arguments["threads"], flush_denormal=flush_denormal):
                return fn(*args, **kwargs)
        return run
    return wrap


def _page_faults(fn, calls: int = 2) -> float:
    """Minor page faults per call of ``fn``, already warm (after :func:`_best_of`): the fresh
    memory it touches, 4 KiB a fault. On a VM each costs microseconds, so a loop that frees and
    reallocates its large buffers every iteration pays for them again and again."""
    import resource

    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(calls):
        fn()
    return (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / calls


def _best_of(fn, repeats: int) -> tuple[float, float]:
    fn()  # warm-up (compilation, allocator)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times)


@_confined()
def bench_plant(batch: int = 32, steps: int = 200, threads: int = 2, repeats: int = 5) -> dict[str, float]:
    """Time motornet and our arm on identical work; returns the timings in seconds."""
    gen = torch.Generator().manual_seed(0)
    U = torch.rand(batch, steps, 6, generator=gen)
    weights = torch.randn(batch, steps, 2, generator=gen)
    arm = Arm()
    s0 = arm.reset(batch_size=batch)
    results: dict[str, float] = {}

    def ours_rollout():
        u = U.clone().requires_grad_(True)
        hand = arm.rollout(s0, u)[..., STATE_LAYOUT["hand"]]
        (hand * weights).sum().backward()

    def ours_steps():
        u = U.clone().requires_grad_(True)
        state, hands = s0, []
        for t, u_t in enumerate(u.unbind(1)):
            state = arm.step(state, u_t)
            hands.append(arm.hand(state))
        (torch.stack(hands, 1) * weights).sum().backward()

    def ours_forward():
        with torch.no_grad():
            arm.rollout(s0, U)

    results["ours_rollout_fwd_bwd"] = _best_of(ours_rollout, repeats)
    results["ours_steps_fwd_bwd"] = _best_of(ours_steps, repeats)
    results["ours_rollout_fwd_nograd"] = _best_of(ours_forward, repeats)
    try:
        import motornet as mn
    except ImportError:  # pragma: no cover - depends on the environment
        mn = None
    if mn is not None:
        eff = mn.effector.RigidTendonArm26(muscle=mn.muscle.MujocoHillMuscle())
        q0 = torch.tensor([START_POSTURE] * batch, dtype=torch.float32)

        def motornet_fwd_bwd():
            u = U.clone().requires_grad_(True)
            eff.reset(options={"batch_size": batch, "joint_state": q0})
            hands = []
            for u_t in u.unbind(1):
                eff.step(u_t)
                hands.append(eff.states["fingertip"])
            (torch.stack(hands, 1) * weights).sum().backward()

        def motornet_fwd():
            with torch.no_grad():
                eff.reset(options={"batch_size": batch, "joint_state": q0})
                for u_t in U.unbind(1):
                    eff.step(u_t)

        results["motornet_fwd_bwd"] = _best_of(motornet_fwd_bwd, max(2, repeats // 2))
        results["motornet_fwd_nograd"] = _best_of(motornet_fwd, max(2, repeats // 2))
    return results


@_confined()
def bench_teacher(batch: int = 32, movement_steps: int = 260, delay_steps: int = 75, threads: int = 1,
                  repeats: int = 5) -> dict[str, tuple[float, float]]:
    """One teacher training iteration on the longest trials (L = 385 steps by default).

    Times the fused closed loop (the training path) and the plain-torch reference, and splits
    the fused iteration into plant (the arm kernels alone, forward and reverse, on the same
    excitations), optimizer (clip + Adam step) and network (the rest). The network part is split
    once more into the fused loop's own work (its autograd node alone, forward and backward, on a
    drive of the same shape, less the plant) and the teacher's code around it (drive and noise,
    output concatenation, loss, and their autograd), of which the two noise draws are timed alone.
    """
    from cabra_models.networks._kernels.teacher_loop import fused_closed_loop
    from cabra_models.networks.teacher import Teacher
    from cabra_models.plant._physics import step_batch, step_batch_backward
    from cabra_models.plant.tasks import make_batch

    with seeded(0):
        teacher = Teacher()
    opt = torch.optim.Adam(teacher.parameters(), lr=1e-3)
    trials = make_batch("FullReach", batch, movement_steps=movement_steps, delay_steps=delay_steps, seed=0)
    res: dict[str, tuple[float, float]] = {}
    last: dict[str, torch.Tensor] = {}

    def iteration(fused: bool):
        def run():
            out = teacher.rollout(trials, generator=torch.Generator().manual_seed(1), fused=fused)
            loss, _ = teacher.loss(out, trials.target)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            last["u"] = out.excitation.detach()
        return run

    def optimizer_only():
        torch.nn.utils.clip_grad_norm_(teacher.parameters(), 1.0)
        opt.step()

    res["fused_fwd_bwd"] = _best_of(iteration(True), repeats)
    res["page_faults"] = (_page_faults(iteration(True)),) * 2
    res["optimizer"] = _best_of(optimizer_only, repeats)
    res["eager_fwd_bwd"] = _best_of(iteration(False), max(2, repeats // 2))
    arm, U = teacher.arm, last["u"].numpy()
    S0 = arm.reset(batch_size=batch).numpy()

    def plant_only():
        L = U.shape[1]
        S = np.empty((L + 1,) + S0.shape, dtype=S0.dtype)
        S[0] = S0
        for t in range(L):
            step_batch(S[t], np.ascontiguousarray(U[:, t]), S[t + 1], arm.packed_params)
        g = np.zeros_like(S0, dtype=np.float64)
        gS, gu = np.empty_like(g), np.empty((batch, 6))
        for t in range(L - 1, -1, -1):
            step_batch_backward(S[t].astype(np.float64), np.ascontiguousarray(U[:, t], dtype=np.float64), g, gS,
                                 gu, arm.packed_params)
            g, gS = gS, g

    gen = torch.Generator().manual_seed(2)
    L, H = U.shape[1], teacher.config.n_hidden
    drive = teacher.config.alpha * teacher.config.noise_state * torch.randn(L, batch, H, generator=gen)
    g_states, g_sigmoid_mean = torch.randn(batch, L + 1, S0.shape[1], generator=gen), torch.randn(H, generator=gen)

    def closed_loop_only():  # with gradients where the loss puts them: the states and the two rate statistics
        W_fb = teacher.W_in[:, -arm.feedback_size:]
        states, _, _, _, hidden_mean, sigmoid_mean = fused_closed_loop(
            drive, W_fb, teacher.W_rec, teacher.readout.weight, teacher.readout.bias, teacher.config.alpha,
            arm.reset(batch_size=batch), arm.packed_params)
        teacher.zero_grad(set_to_none=True)
        torch.autograd.backward([states, hidden_mean, sigmoid_mean], [g_states, torch.tensor(1.0), g_sigmoid_mean])

    def noise_only():  # the training's two draws, as Teacher.rollout makes them (same generator, same order)
        noise_gen = torch.Generator().manual_seed(1)
        torch.randn(batch, L, teacher.config.n_inputs, generator=noise_gen)
        torch.randn(batch, L, H, generator=noise_gen)

    res["plant"] = _best_of(plant_only, repeats)
    res["closed_loop"] = _best_of(closed_loop_only, repeats)
    res["noise"] = _best_of(noise_only, repeats)
    res["steps"] = (float(trials.n_steps), float(trials.n_steps))
    return res


def teacher_arithmetic(batch: int = 32, steps: int = 385, hidden: int = 256, feedback: int = 14) -> float:
    """GMAC of one teacher iteration's matrix products: per step and row, the RNN's
    (H + feedback) x H product forward, its transpose in the reverse loop and its share of the
    weight gradient (the readout's, with 6 outputs, left out).

    >>> teacher_arithmetic(batch=1, steps=1, hidden=2, feedback=1)
    1.8e-08
    """
    return 3 * batch * steps * hidden * (hidden + feedback) / 1e9


def _report_teacher(res: dict[str, tuple[float, float]], batch: int, threads: int) -> None:
    L = int(res["steps"][0])
    fused = res["fused_fwd_bwd"][0] + res["optimizer"][0]
    print(f"teacher iteration: batch {batch}, {L} steps (the longest trials), {threads} thread(s), best of repeats")
    print(f"  fused closed loop, whole iteration     {fused * 1e3:8.1f} ms")
    print(f"    plant (arm kernels, fwd + bwd)       {res['plant'][0] * 1e3:8.1f} ms")
    print(f"    network (RNN, loss, glue)            {(res['fused_fwd_bwd'][0] - res['plant'][0]) * 1e3:8.1f} ms")
    print(f"      fused loop (RNN steps, BPTT, dW)   {(res['closed_loop'][0] - res['plant'][0]) * 1e3:8.1f} ms")
    print(f"      teacher code around it            {(res['fused_fwd_bwd'][0] - res['closed_loop'][0]) * 1e3:8.1f} ms"
          "   (drive, noise, loss, their autograd)")
    print(f"        of which the noise draws         {res['noise'][0] * 1e3:8.1f} ms"
          "   (two torch.randn, the training's generator)")
    print(f"    optimizer (clip + Adam)              {res['optimizer'][0] * 1e3:8.1f} ms")
    print(f"  page faults per iteration              {res['page_faults'][0]:8.0f}      "
          f"({res['page_faults'][0] * 4 / 1024:.0f} MiB of fresh memory)")
    eager = res["eager_fwd_bwd"][0] + res["optimizer"][0]
    print(f"  plain-torch reference, whole iteration {eager * 1e3:8.1f} ms   ({eager / fused:.2f}x the fused path)")
    work, rate = teacher_arithmetic(batch, L), matmul_rate()
    products = work / rate / threads
    print(f"  arithmetic: {work:.2f} GMAC of RNN products, at {rate:.0f} GMAC/s a thread {products * 1e3:.1f} ms; "
          f"with the noise draws and the plant above, a floor of "
          f"{(products + res['noise'][0] + res['plant'][0]) * 1e3:.1f} ms")
    print(_goal_line("teacher", fused))


def _report_plant(res: dict[str, tuple[float, float]], batch: int, steps: int, threads: int) -> None:
    print(f"plant: batch {batch}, {steps} steps, {threads} threads, best (median) of repeats")
    ref = res.get("motornet_fwd_bwd")
    ref_fwd = res.get("motornet_fwd_nograd")
    rows = [
        ("motornet 0.3.0, fwd+bwd", "motornet_fwd_bwd", None),
        ("ours, fused rollout, fwd+bwd", "ours_rollout_fwd_bwd", ref),
        ("ours, per-step (closed loop), fwd+bwd", "ours_steps_fwd_bwd", ref),
        ("motornet 0.3.0, forward only", "motornet_fwd_nograd", None),
        ("ours, fused rollout, forward only", "ours_rollout_fwd_nograd", ref_fwd),
    ]
    for label, key, base in rows:
        if key not in res:
            print(f"  {label:<42} (motornet not installed: pip install -e \".[bench]\")")
            continue
        best, median = res[key]
        ratio = f"   {base[0] / best:7.1f}x faster than motornet" if base else ""
        print(f"  {label:<42} {best * 1e3:9.2f} ms ({median * 1e3:.2f}){ratio}")
    if ref is not None:
        print(_goal_line("plant", ref[0] / res["ours_steps_fwd_bwd"][0]))


def student_arithmetic(batch: int = 32, steps: int = 300, hidden: int = 256, n_codes: int = 10,
                       adapters: bool = True) -> dict[str, float]:
    """Multiply-adds (GMAC) of one student training iteration's matrix products, by where they run.

    ``"float32"``: the encoder's LSTM (input and recurrent products, forward, and both gradients
    backward: 6 B L H 4H) and the decoder's two loops through time (per step and row, forward and
    again in reverse: the gates' two H x 4H products and each of the two slots' two H x H adapter
    products). ``"after the loops"``: the decoder's weight gradients over all B L rows (the same
    products once more) and the codes' gradient (per row, one slot's K/2 valid codes, two H x H
    products each); bfloat16 where the CPU has the units (:mod:`cabra_models.networks._kernels.student_decoder`).
    The small products (readout, feedback, heads) are left out; ``adapters=False`` counts the
    decoder without the bank (``bench student --no-adapters``).

    >>> a = student_arithmetic(batch=1, steps=1, hidden=1, n_codes=2)
    >>> a["encoder LSTM"], a["decoder loops"], a["after the loops"]
    (2.4e-08, 2.4e-08, 1.4e-08)
    """
    rows, H = batch * steps, hidden
    bank = 2 * 2 * H * H if adapters else 0  # two slots' adapters
    per_row = 2 * H * 4 * H + bank  # + the gates
    encoder = 6 * rows * H * 4 * H
    loops = 2 * rows * per_row
    after = rows * per_row + (rows * (n_codes // 2) * 2 * H * H if adapters else 0)
    return {"encoder LSTM": encoder / 1e9, "decoder loops": loops / 1e9, "float32": (encoder + loops) / 1e9,
            "after the loops": after / 1e9}


@_confined(flush_denormal=True)  # as training does
def bench_student(batch: int = 32, steps: int = 300, threads: int = 2, repeats: int = 5,
                  adapters: bool = True, impls=("fused", "reference")) -> dict[str, tuple[float, float]]:
    """Seconds per student training iteration (best, median of ``repeats``) with the fused decoder
    and with the plain-autograd reference decoder (every adapter at every step), and the fused
    iteration's parts."""
    from cabra_models.networks.student import Student, StudentBatch, StudentConfig

    gen = torch.Generator().manual_seed(0)
    with seeded(0):
        student = Student(StudentConfig(use_adapters=adapters))
    B, L = batch, steps
    data = StudentBatch(obs=torch.rand(B, L, 18, generator=gen), excitation=0.2 * torch.rand(B, L, 6, generator=gen),
                        cues=torch.rand(B, L, 4, generator=gen), hand=0.1 * torch.rand(B, L + 1, 2, generator=gen),
                        task_index=torch.arange(B) % 5, midpoint=torch.full((B,), max(L - 125, L // 2)))
    opt = torch.optim.Adam(student.parameters(), lr=1e-4)
    seeds = iter(range(10 ** 6))
    parts: dict[str, list[float]] = {}

    def iteration(impl: str):
        t = [time.perf_counter()]
        enc = student.encode(data.obs, data.excitation, generator=torch.Generator().manual_seed(next(seeds)))
        t.append(time.perf_counter())
        decode = student.decode if impl == "fused" else student.decode_reference
        dec = decode(data.cues, enc.z, enc.sigma)
        t.append(time.perf_counter())
        loss, _ = student.loss(data, enc, dec)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        t.append(time.perf_counter())
        torch.nn.utils.clip_grad_norm_(student.parameters(), 1.0)
        opt.step()
        t.append(time.perf_counter())
        if impl == "fused":
            for name, a, b in zip(("encoder forward", "decoder forward", "losses + backward", "optimizer"), t, t[1:]):
                parts.setdefault(name, []).append(b - a)

    out = {}
    for impl in impls:
        out[impl] = _best_of(lambda: iteration(impl), repeats)
        if impl == "fused":  # while the fused iteration is warm
            out["page_faults"] = _page_faults(lambda: iteration("fused"), calls=1)
    out["parts"] = {k: statistics.median(v) for k, v in parts.items()}
    return out


@_confined()
def bench_adapters(batch: int = 32, hidden: int = 256, n_codes: int = 10, threads: int = 1,
                   repeats: int = 500) -> dict[str, dict[str, float]]:
    """The adapter bank's forward for one decoder step, D_s = tanh(h W_in[k_s]^T) W_out[k_s]^T for
    two slots, in three layouts (checked equal): ``{layout: {"us": median microseconds per step,
    "mmac": multiply-adds (millions, padding included)}}`` and ``"weights_mb"``, the adapter
    weights a step reads. Codes: slot 0 from the first half of the bank, slot 1 from the second
    (the phase mask), uniform over the batch rows."""
    from cabra_models.networks._kernels.numpy_ops import mm_into, one_blas_thread, tanh_
    from cabra_models.networks._kernels.student_decoder import _code_blocks
    from cabra_models.networks.student import Student, StudentConfig

    B, H, K = batch, hidden, n_codes
    gen = torch.Generator().manual_seed(0)
    codes = torch.stack([torch.randint(0, K // 2, (B,), generator=gen),
                         torch.randint(K // 2, K, (B,), generator=gen)], 1)
    W_in_T = (torch.randn(K, H, H, generator=gen) / H ** 0.5).transpose(1, 2).contiguous()  # as the decoder's
    W_out_T = (torch.randn(K, H, H, generator=gen) / H ** 0.5).transpose(1, 2).contiguous()
    h = torch.randn(B, H, generator=gen)
    outs = {name: torch.empty(2 * B, H) for name in ("per code", "slots merged", "padded bmm")}
    u, d = torch.empty(2 * B, H), torch.empty(2 * B, H)

    def blockwise(perm, blocks, rows, out):  # rows sorted by code: one product per code each way
        hs = h.index_select(0, rows)
        for code, a, b in blocks:
            mm_into(hs[a:b], W_in_T[code], u[a:b])
        tanh_(u[:rows.numel()])
        for code, a, b in blocks:
            mm_into(u[a:b], W_out_T[code], d[a:b])
        out.index_copy_(0, perm, d[:rows.numel()])

    slots = [_code_blocks(codes[:, s]) for s in range(2)]
    per_slot_out = [outs["per code"][:B], outs["per code"][B:]]

    def per_code():
        for (perm, blocks), out in zip(slots, per_slot_out):
            blockwise(perm, blocks, perm, out)

    merged_perm, merged_blocks = _code_blocks(codes.T.reshape(-1))  # rows (slot, b) -> h row b
    merged_rows = merged_perm % B

    def slots_merged():
        blockwise(merged_perm, merged_blocks, merged_rows, outs["slots merged"])

    present = [code for code, _, _ in merged_blocks]
    width = max(b - a for _, a, b in merged_blocks)
    pad = torch.full((len(present), width), B, dtype=torch.long)  # row B of h_pad is zero
    for j, (_, a, b) in enumerate(merged_blocks):
        pad[j, :b - a] = merged_rows[a:b]
    real = torch.cat([torch.arange(j * width, j * width + b - a) for j, (_, a, b) in enumerate(merged_blocks)])
    W_in_p, W_out_p = W_in_T[present].contiguous(), W_out_T[present].contiguous()
    h_pad = torch.cat([h, torch.zeros(1, H)])

    def padded_bmm():
        hs = h_pad.index_select(0, pad.view(-1)).view(len(present), width, H)
        out = torch.bmm(torch.bmm(hs, W_in_p).tanh_(), W_out_p)
        outs["padded bmm"].index_copy_(0, merged_perm, out.view(-1, H).index_select(0, real))

    layouts = {"per code": (per_code, 2 * B), "slots merged": (slots_merged, 2 * B),
               "padded bmm": (padded_bmm, len(present) * width)}
    res: dict = {}
    with one_blas_thread():
        for name, (fn, rows) in layouts.items():
            res[name] = {"us": _best_of(fn, repeats)[1] * 1e6, "mmac": 2 * rows * H * H / 1e6}
    student = Student(StudentConfig(n_hidden=H, n_codes=K))  # the model's own formula, for the check
    with torch.no_grad():
        student.adapter_in.copy_(W_in_T.transpose(1, 2))
        student.adapter_out.copy_(W_out_T.transpose(1, 2))
        every = student.adapter_perturbation(h)  # (K, B, H)
    rows = torch.arange(B)
    ref = torch.cat([every[codes[:, 0], rows], every[codes[:, 1], rows]])
    for name, out in outs.items():
        if not torch.allclose(out, ref, atol=1e-5):
            raise AssertionError(f"adapter layout {name!r} differs from Student.adapter_perturbation")
    res["weights_mb"] = 2 * len(present) * H * H * 4 / 1e6
    return res


@_confined()
def bench_ops(threads: int = 1, repeats: int = 200, sizes: dict | None = None) -> dict[str, dict[str, float]]:
    """torch against numpy on the operations :mod:`cabra_models.networks._kernels.numpy_ops` hands to numpy,
    at the fused loops' shapes: ``{case: {"torch_us": ..., "numpy_us": ...}}`` (medians, each
    result checked equal to 1e-5). ``sizes`` replaces the shapes (for tests)."""
    from cabra_models.networks._kernels.numpy_ops import (
        mm_into,
        one_blas_thread,
        tanh_into,
    )

    sizes = sizes or {"tanh (32, 256): a decoder step's": (32, 256),
                      "tanh (4096, 1280): a code-gradient chunk's": (4096, 1280),
                      "(6, 256) x (256, 256): an adapter block's": (6, 256, 256),
                      "(11, 256) x (256, 256): an adapter block's": (11, 256, 256),
                      "(32, 256) x (256, 6): the student's readout": (32, 256, 6),
                      "(32, 6) x (6, 256): readout reverse, in torch": (32, 6, 256),
                      "(32, 14) x (14, 256): feedback, in torch": (32, 14, 256),
                      "(32, 256) x (256, 1024): the LSTM's, in torch": (32, 256, 1024)}
    gen = torch.Generator().manual_seed(0)
    res = {}
    with one_blas_thread():
        for name, shape in sizes.items():
            if len(shape) == 2:
                x, out_t, out_n = torch.randn(*shape, generator=gen), torch.empty(shape), torch.empty(shape)
                ours = functools.partial(torch.tanh, x, out=out_t)
                theirs = functools.partial(tanh_into, x, out_n)
            else:
                m, k, n = shape
                a, b = torch.randn(m, k, generator=gen), torch.randn(k, n, generator=gen) / k ** 0.5
                out_t, out_n = torch.empty(m, n), torch.empty(m, n)
                ours = functools.partial(torch.mm, a, b, out=out_t)
                theirs = functools.partial(mm_into, a, b, out_n)
            res[name] = {"torch_us": _best_of(ours, repeats)[1] * 1e6, "numpy_us": _best_of(theirs, repeats)[1] * 1e6}
            if not torch.allclose(out_t, out_n, rtol=1e-5, atol=1e-6):
                raise AssertionError(f"{name}: numpy's result differs from torch's")
    return res


def student_iterations_job(config: dict, seed: int, folder) -> dict:
    """A sweep job (``cabra_models.bench:student_iterations_job``): ``config["iterations"]`` fused
    student training iterations at one thread (batch 32, 300 steps); the median seconds each."""
    res = bench_student(threads=1, repeats=int(config["iterations"]), impls=("fused",))
    return {"seconds_per_iteration": res["fused"][1]}


def bench_sweep(iterations: int = 8) -> dict[str, float]:
    """Median seconds per student iteration of two jobs run side by side, per engine."""
    import concurrent.futures
    import multiprocessing
    import tempfile

    import dask
    from distributed import Client, LocalCluster

    from cabra_models.training.sweep import WORKER_CONFIG, Job, run_sweep

    jobs = [Job("bench", "cabra_models.bench:student_iterations_job", {"iterations": iterations}, seed)
            for seed in (0, 1)]
    out = {}
    with concurrent.futures.ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        res = list(pool.map(student_iterations_job, [j.config for j in jobs], [0, 1], [None, None]))
    out["plain processes"] = statistics.mean(r["seconds_per_iteration"] for r in res)

    def on(client) -> float:
        report = run_sweep(jobs, tempfile.mkdtemp(), client=client, progress=False)
        if report.failed:
            raise RuntimeError(report.summary())
        return statistics.mean(r["seconds_per_iteration"] for r in report.finished.values())

    def on_cluster(settings: dict) -> float:
        environ = dict(os.environ)  # the nanny writes its pre-spawn variables into ours, for good
        try:
            with dask.config.set(settings), LocalCluster(n_workers=2, threads_per_worker=1,
                                                         dashboard_address=None) as cluster, Client(cluster) as c:
                return on(c)
        finally:
            os.environ.clear()
            os.environ.update(environ)

    out["dask, default worker settings"] = on_cluster({})
    out["dask, the sweep's settings"] = on_cluster(WORKER_CONFIG)
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m cabra_models.bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="what", required=True)
    p = sub.add_parser("plant", help="our arm against motornet")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=5)
    p = sub.add_parser("teacher", help="one teacher training iteration, split into plant / network / optimizer")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeats", type=int, default=5)
    p = sub.add_parser("student", help="one student training iteration")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--no-adapters", action="store_true")
    p = sub.add_parser("adapters", help="one decoder step of the adapter bank in three layouts")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeats", type=int, default=500)
    p = sub.add_parser("ops", help="torch against numpy on the loops' tanh and small products")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeats", type=int, default=200)
    p = sub.add_parser("sweep", help="two student jobs side by side: plain processes against dask")
    p.add_argument("--iterations", type=int, default=8)
    args = parser.parse_args(argv)
    print(machine())
    load = os.getloadavg()[0]
    if load > 0.5:
        print(f"warning: load average {load:.2f}: other processes share the cores, timings are unreliable")
    if args.what == "plant":
        res = bench_plant(args.batch, args.steps, args.threads, args.repeats)
        _report_plant(res, args.batch, args.steps, args.threads)
    if args.what == "student":
        res = bench_student(args.batch, args.steps, args.threads, args.repeats, not args.no_adapters)
        print(f"student iteration: batch {args.batch}, {args.steps} steps, {args.threads} threads, "
              f"{'no adapters' if args.no_adapters else 'K=10 adapters'}")
        for impl in ("fused", "reference"):
            print(f"  {impl:9s} decoder: best {res[impl][0]:.3f} s, median {res[impl][1]:.3f} s")
        print(f"  fused / reference: {res['reference'][0] / res['fused'][0]:.2f}x faster (best of {args.repeats})")
        print("  fused iteration, median parts: " + ", ".join(f"{k} {v:.3f} s" for k, v in res["parts"].items()))
        print(f"  fused iteration, page faults: {res['page_faults']:.0f} "
              f"({res['page_faults'] * 4 / 1024:.0f} MiB of fresh memory)")
        work, rate = student_arithmetic(args.batch, args.steps, adapters=not args.no_adapters), matmul_rate()
        print(f"  arithmetic: {work['float32']:.1f} GMAC in float32 (encoder LSTM {work['encoder LSTM']:.1f}, "
              f"decoder loops {work['decoder loops']:.1f}), {work['after the loops']:.1f} after the loops "
              f"(bfloat16 where native); the float32 part alone at {rate:.0f} GMAC/s a thread: "
              f"{work['float32'] / rate:.2f} s on one thread, {work['float32'] / rate / 2:.2f} s on two")
        if not args.no_adapters and (args.batch, args.steps) == (32, 300):
            print(_goal_line("student", res["fused"][0]))
    elif args.what == "adapters":
        res = bench_adapters(threads=args.threads, repeats=args.repeats)
        print(f"adapter bank, one decoder step: batch 32, H=256, K=10, two slots, {args.threads} thread(s); "
              f"the step reads {res.pop('weights_mb'):.1f} MB of adapter weights")
        for name, r in res.items():
            print(f"  {name:13s} {r['us']:7.1f} us per step, {r['mmac']:5.1f} M multiply-adds, "
                  f"{1e3 * r['mmac'] / r['us']:5.1f} GMAC/s")
    elif args.what == "ops":
        print(f"torch against numpy, {args.threads} torch thread(s), numpy's BLAS at one; median microseconds:")
        for name, r in bench_ops(args.threads, args.repeats).items():
            print(f"  {name:46s} torch {r['torch_us']:8.1f}   numpy {r['numpy_us']:8.1f}   "
                  f"({r['torch_us'] / r['numpy_us']:.2f}x)")
    elif args.what == "sweep":
        res = bench_sweep(args.iterations)
        base = res["plain processes"]
        print(f"two student jobs side by side, one thread each, median of {args.iterations} iterations:")
        for name, sec in res.items():
            print(f"  {name:32s} {sec:.3f} s per iteration  ({sec / base:.2f}x plain processes)")
    elif args.what == "teacher":
        _report_teacher(bench_teacher(args.batch, threads=args.threads, repeats=args.repeats), args.batch,
                        args.threads)


if __name__ == "__main__":
    main()
