"""The plumbing every agent shares and no researcher needs to change, in one module (as CleanRL's scripts import
cleanrl_utils): the process set-up (line-buffered output, torch threads, denormals, float32 precision on a GPU), Adam's
implementation, the replay-memory check, the resume arguments, the finite-value guards and the SIGTERM stop, the loop's
checkpoint step, atomic checkpoint files and their identity-checked load, gradient norms, the log window, the
evaluation's log lines and the progress line.

What a researcher changes stays in each agent's own file: Args, check_args, make_env, the networks, the buffer and its
slicing, the updates, evaluation, what a checkpoint stores, and the loop. Each helper takes what is the agent's own (its
script name, its checkpoint format, its Args class) as arguments, so one copy serves every agent.
"""

import collections
import os
import signal
import sys
import time
from dataclasses import fields, replace

import numpy as np
import torch


def cpu_threads():
    """torch's threads without --threads: OMP_NUM_THREADS where it is set, else the CPUs this process may use (its affinity
    mask, as SLURM's cpusets set it, capped by a cgroup v2 CPU quota), not the machine's count."""
    if os.environ.get("OMP_NUM_THREADS", "").isdigit() and int(os.environ["OMP_NUM_THREADS"]) > 0:
        return int(os.environ["OMP_NUM_THREADS"])
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    try:
        with open("/sys/fs/cgroup/cpu.max") as f:
            quota, period = f.read().split()
        if quota != "max":
            n = min(n, max(1, int(quota) // int(period)))
    except (OSError, ValueError):
        pass
    return n


def set_up_process(threads):
    """What every run does first: every printed line reaches a redirected log when it is printed (nohup, a sweep's log,
    SLURM's output file; Python would otherwise hold stdout in 8 KB blocks), torch gets as many threads as this process
    has CPUs (torch's default counts the machine's, which oversubscribes a shared node), and denormal floats (below
    1.2e-38) are flushed to zero: the tiny activations and gradients of a collapsed backbone make CPU kernels several
    times slower (bench/denormal.py), and no value above that range changes. Prints the thread count."""
    if hasattr(sys.stdout, "reconfigure"):  # a text stream (a notebook's may be another kind of object)
        sys.stdout.reconfigure(line_buffering=True)
    torch.set_num_threads(threads or cpu_threads())
    torch.set_flush_denormal(True)
    print(
        f"torch threads: {torch.get_num_threads()}"
        + ("" if threads else " (OMP_NUM_THREADS, else the CPUs this process may use; --threads sets it)")
    )


def set_precision(device, tf32):
    """float32 means float32 unless tf32 (--tf32): TensorFloat-32 (a 10-bit mantissa) in CUDA matmuls and cuDNN
    convolutions, faster on Ampere and later GPUs. torch's defaults differ by kind (matmuls IEEE float32, cuDNN
    convolutions TF32), so both are set; a run on a GPU prints the device and the choice. A CPU has no TF32 (nothing
    that runs there changes)."""
    precision = "tf32" if tf32 else "ieee"
    torch.backends.cuda.matmul.fp32_precision = precision
    torch.backends.cudnn.fp32_precision = precision
    if device.type == "cuda":
        choice = "on (--tf32)" if tf32 else "off (float32; --tf32 turns it on)"
        print(f"CUDA device: {torch.cuda.get_device_name(device)}; TF32 matmuls and convolutions: {choice}")


def adam_options(compiled, device):
    """Adam's implementation for a run: fused (one kernel over all parameters, the fastest eagerly), but under --compile
    on CUDA foreach and capturable (its state on the device), which torch.compile traces into the update's CUDA graph:
    it would skip the fused kernel (torch 2.13 wraps it in torch.compiler.disable) and run the step eagerly between
    graphs. On a CPU the fused kernel stays under --compile too: a CPU refuses capturable, and foreach without it takes
    no tensor learning rate (PPO anneals one). Each gives the same update up to float rounding."""
    graphs = compiled and device.type == "cuda"
    return dict(fused=not graphs, foreach=graphs, capturable=graphs)


def host_memory():
    """Bytes of host memory available to this process (a container's or SLURM job's limit where one is set); None where
    the system does not say."""
    try:
        with open("/proc/meminfo") as f:
            available = next(int(line.split()[1]) * 1024 for line in f if line.startswith("MemAvailable:"))
    except (OSError, ValueError, StopIteration):
        return None
    try:
        with open("/sys/fs/cgroup/memory.max") as f:
            limit = f.read().strip()
        with open("/sys/fs/cgroup/memory.current") as f:
            return available if limit == "max" else min(available, int(limit) - int(f.read()))
    except (OSError, ValueError):
        return available


def check_memory(needed, buffer_size, num_envs, cuda=False, to_host=0):
    """Stop before any work if the replay buffer cannot fit where it lives: the training device's memory (a GPU's free
    memory, from its driver, where --cuda finds one), else the host's. Without it a run that does not fit fails with an
    allocator's message: on a GPU at the start, on a CPU hours in (its pages are mapped as steps are written). to_host:
    the bytes of a store that may stay in the host's pinned memory where the GPU cannot hold the whole buffer (the RGB
    agents' frames); returns whether it must."""

    def refuse(what, needed, available, where):
        fits = max(num_envs, int(buffer_size * available / needed) // num_envs * num_envs)
        raise ValueError(
            f"--buffer-size {buffer_size} needs {needed / 2**30:.2f} GiB of {what} but "
            f"{available / 2**30:.2f} GiB of {where} are available: use --buffer-size {fits} or less"
        )

    if cuda and torch.cuda.is_available():
        free, where = torch.cuda.mem_get_info()[0], f"free memory on {torch.cuda.get_device_name()}"
        if needed <= free:
            return False
        if not to_host or needed - to_host > free:
            refuse("replay buffer" if not to_host else "replay buffer besides its frames", needed - to_host, free, where)
        host = host_memory()
        if host is not None and to_host > host:
            refuse("frames, on the host beside the GPU", to_host, host, "host memory")
        return True
    host = host_memory()
    if host is not None and needed > host:
        refuse("replay buffer", needed, host, "host memory")
    return False


def resumed_args(cli_args, checkpoint, machine, evaluation=()):
    """The arguments of a run continued (--resume) or evaluated (--eval-checkpoint) from a checkpoint: the checkpoint's
    own, so the networks match, except the fields named in `machine` (this machine's: threads, compile, ...) and, under
    --eval-checkpoint, those in `evaluation` (where the evaluation runs: its episodes, video, device), which come from
    the command line."""
    keep = (*machine, *evaluation) if cli_args.eval_checkpoint else tuple(machine)
    return replace(type(cli_args)(**checkpoint["args"]), **{name: getattr(cli_args, name) for name in keep})


def nonfinite(named_values):
    """The names of the non-finite entries of (name, tensor or float) pairs: a NaN or inf anywhere in a tensor makes its norm
    non-finite, so one foreach norm and one host sync check them all."""
    names, values = zip(*named_values)
    tensors = [torch.as_tensor(v, dtype=torch.float32).reshape(-1) for v in values]
    finite = torch.stack(torch._foreach_norm(tensors)).isfinite().tolist()
    return [name for name, ok in zip(names, finite) if not ok]


def nonfinite_env_output(actions, next_obs, rewards, infos):
    """ "env E's FIELD" for the first non-finite action taken, or observation, reward or final observation returned, of
    a vector-env step (a policy with non-finite weights shows first in its actions)."""
    final_obs = infos.get("final_obs")
    fields_ = [("action", actions), ("observation", next_obs), ("reward", rewards)]
    if final_obs is not None:
        fields_.append(("final observation", [np.zeros(1) if o is None else np.asarray(o) for o in final_obs]))
    for field, values in fields_:
        for env, value in enumerate(values):
            if not np.isfinite(value).all():
                return f"env {env}'s {field} {np.asarray(value).reshape(-1)[:8].tolist()}"
    return None


class RunGuard:
    """A run's two ways to end early, for the script named `script`. A non-finite value stops it at once (stop: exit
    status 1, so sweeps list it as failed), naming the value and the last good checkpoint. SIGTERM (a job's time limit,
    a SLURM preemption, `kill PID`) only asks it to stop: the loop ends the step it is in (never stopping in
    mid-update), checkpoints that step with --save-model, and exits with 143 (exit_on_request). Creating the guard
    installs the SIGTERM handler; last_checkpoint is the file to --resume from, kept up to date by the loop."""

    def __init__(self, script, last_checkpoint=None):
        self.script, self.last_checkpoint, self.received = script, last_checkpoint, []
        signal.signal(signal.SIGTERM, lambda signum, frame: self.received.append(signum))

    @property
    def stop_requested(self):
        """whether SIGTERM has arrived"""
        return bool(self.received)

    def stop(self, global_step, what):
        """End the run at the first non-finite value, in one line that names it (exit status 1: sweeps list it as failed)."""
        raise SystemExit(
            f"{self.script}: error: step {global_step}: non-finite {what}; stopped without "
            f"writing a checkpoint; the last good one: {self.last_checkpoint or 'none (no checkpoint was written)'}"
        )

    def check_weights(self, global_step, *modules):
        """Stop if any parameter of the modules went non-finite since the last log window (checked before a checkpoint
        is written, so the last good one is kept)."""
        bad = nonfinite([named for module in modules for named in module.named_parameters()])
        if bad:
            self.stop(global_step, "weights " + ", ".join(bad[:4]))

    def checkpoint(self, path, save, global_step, writer, *modules):
        """Write the loop's checkpoint: stop first if a weight of the modules went non-finite (the last good checkpoint
        is kept), flush the log so that it holds every step up to the checkpoint (a kill after it loses none of them),
        then save(path, global_step=global_step) and make path the one to --resume from."""
        self.check_weights(global_step, *modules)
        writer.flush()
        self.last_checkpoint = path
        save(path, global_step=global_step)

    def exit_if_requested(self, where, writer):
        """After a whole step (or iteration): if SIGTERM has arrived, close the log and exit_on_request."""
        if self.stop_requested:
            writer.close()
            self.exit_on_request(where)

    def exit_on_request(self, where):
        """The end of a run that SIGTERM stopped: one line that names the checkpoint to --resume from, and exit status 143
        (a shell's status for a process that SIGTERM ended: sweeps count the run as not finished and continue it)."""
        resume = "no checkpoint (no --save-model)"
        if self.last_checkpoint:
            resume = f"continue with --resume {self.last_checkpoint}"
        print(f"{self.script}: stopped by SIGTERM at {where}: {resume}", file=sys.stderr)
        raise SystemExit(128 + signal.SIGTERM)


def reached(global_step, freq, steps_per_iteration):
    """Whether this iteration's step reaches or passes a multiple of freq (0: never): global_step moves
    steps_per_iteration (num_envs, or PPO's batch) at a time, so the iteration that crosses a multiple counts."""
    return freq > 0 and global_step % freq < steps_per_iteration


def write_evaluation(writer, global_step, returns, lengths, early, success=None):
    """Log one evaluation (the arrays an agent's evaluate returns) under CleanRL-style eval/ tags and print its line:
    the mean return and length, the mean reward of each early step of the episodes (eval/early_reward_KK, the RQ3
    measure), and, for a task that reports success (success: per episode, once and at its end), both success rates."""
    writer.add_scalar("eval/episodic_return", returns.mean(), global_step)
    writer.add_scalar("eval/episodic_length", lengths.mean(), global_step)
    for k, r in enumerate(np.nanmean(early, axis=0) if len(early[0]) else []):
        writer.add_scalar(f"eval/early_reward_{k:02d}", r, global_step)
    if success is not None and not np.isnan(success).all():  # a task that reports success
        writer.add_scalar("eval/success_once", np.nanmean(success[:, 0]), global_step)
        writer.add_scalar("eval/success_at_end", np.nanmean(success[:, 1]), global_step)
    print(f"eval at step {global_step}: eval/episodic_return {returns.mean():.2f} +- {returns.std():.2f}")


def save_atomically(state, path):
    """torch.save(state) to path atomically: into a temporary file in the same folder, flushed and fsynced, then renamed
    over path, so the previous checkpoint stays whole until the new one is complete (a kill or a full disk mid-write
    loses nothing)."""
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        with open(tmp, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def rng_state():
    """torch's random states, for a checkpoint: the CPU generator's (torch_rng) and every CUDA device's (cuda_rng, empty
    without CUDA), so a resumed run continues both noise streams."""
    cuda = torch.cuda.get_rng_state_all() if torch.cuda.is_available() else []
    return {"torch_rng": torch.get_rng_state(), "cuda_rng": cuda}


def restore_rng(checkpoint):
    """Continue a checkpoint's random streams: the CPU generator's, and the CUDA devices' where this machine has as many as
    the run that wrote it (a checkpoint written on a CPU, or by a version that stored no cuda_rng, holds none)."""
    torch.set_rng_state(checkpoint["torch_rng"])
    cuda = checkpoint.get("cuda_rng") or []
    if cuda and torch.cuda.is_available() and len(cuda) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(cuda)


def load_checkpoint(path, script, checkpoint_format, args_class):
    """A checkpoint that `script` wrote, in its format `checkpoint_format`, with arguments its `args_class` knows; any
    other file is a ValueError that says what it is."""
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # a truncated file, or not a torch file at all
        raise ValueError(
            f"{path} is not a readable checkpoint ({type(e).__name__}): truncated, or another kind of file"
        ) from None
    if not isinstance(checkpoint, dict) or "script" not in checkpoint or "args" not in checkpoint:
        raise ValueError(f"{path} is not a checkpoint of this project's agents (it records no script)")
    if checkpoint["script"] != script:
        raise ValueError(f"{path} was written by {checkpoint['script']}, not {script}: load it with {checkpoint['script']}")
    if checkpoint.get("format") != checkpoint_format:
        raise ValueError(
            f"{path} has checkpoint format {checkpoint.get('format')}; this {script} reads format {checkpoint_format}"
        )
    unknown = sorted(set(checkpoint["args"]) - {f.name for f in fields(args_class)})
    if unknown:
        raise ValueError(f"{path} has arguments this version of {script} does not know: {', '.join(unknown)}")
    return checkpoint


def grad_norm(parameters):
    """The global L2 norm of the gradients, as one foreach norm on the device (no host sync); a group with no gradient
    (a frozen backbone's) gives a zero on the parameters' device, so a CUDA graph holds no CPU tensor."""
    parameters = list(parameters)
    grads = [p.grad for p in parameters if p.grad is not None]
    if grads:
        return torch.nn.utils.get_total_norm(grads)
    return torch.zeros((), device=parameters[0].device if parameters else None)


class LogWindow:
    """The training statistics of the last `log_freq` updates: summed on the device as they come, and written as their
    means (each over the updates that computed it) with one host sync per window, beside charts/SPS and
    charts/update_time (seconds per env step in the updates). A non-finite mean stops the run through `guard`."""

    def __init__(self, log_freq, guard):
        self.log_freq, self.guard = log_freq, guard
        self.clear()

    def clear(self):
        self.sums, self.counts, self.updates, self.update_seconds, self.update_steps = {}, {}, 0, 0.0, 0

    def add(self, stats, update_seconds, env_steps, updates=1):
        """The statistics of `updates` updates (tensors, not synced), their wall time and the env steps they served.
        stats is one dict, or a list of the dicts they returned in order (SAC's --utd updates of one env step, each with
        its policy steps; PPO's minibatch updates of one iteration, added as one with log_freq 1): a key that comes
        several times counts each time."""
        for k, v in (item for d in ([stats] if isinstance(stats, dict) else stats) for item in d.items()):
            self.sums[k] = self.sums.get(k, 0.0) + v
            self.counts[k] = self.counts.get(k, 0) + 1
        self.updates += updates
        self.update_seconds += update_seconds
        self.update_steps += env_steps

    def write_if_full(self, writer, global_step, sps):
        """Once log_freq updates are in: write the window's means at global_step, stop on a non-finite one, start anew."""
        if self.updates < self.log_freq:
            return
        logged = {k: (v / self.counts[k]).item() for k, v in self.sums.items()}  # the window's one host sync
        for k, v in logged.items():
            writer.add_scalar(k, v, global_step)
        bad = [f"{k} = {v}" for k, v in logged.items() if not np.isfinite(v)]
        if bad:
            self.guard.stop(global_step, ", ".join(bad))
        writer.add_scalar("charts/SPS", sps, global_step)
        writer.add_scalar("charts/update_time", self.update_seconds / self.update_steps, global_step)
        self.clear()


class Progress:
    """The console's progress line, about every `seconds`: the step, env steps per second and the time left, both from
    the last `window` lines' stretch of the run (a few minutes), not from the average since the start, which the fast
    random-action steps before learning starts would inflate. sps() is that average since the start, CleanRL's
    charts/SPS."""

    def __init__(self, start_step, total_steps, seconds=30.0, window=10):
        self.start_time = self.last_print = time.time()
        self.start_step, self.total_steps, self.seconds = start_step, total_steps, seconds
        self.marks = collections.deque([(self.start_time, start_step)], maxlen=window + 1)

    def sps(self, global_step):
        """env steps per second since this start of the run"""
        return (global_step - self.start_step) / (time.time() - self.start_time)

    def due(self):
        """whether the next line is due"""
        return time.time() - self.last_print > self.seconds

    def print(self, global_step, details):
        """The line at global_step, ending with the agent's own details (its last return, its replay memory, ...)."""
        now = time.time()
        self.marks.append((now, global_step))
        (then, step_then), self.last_print = self.marks[0], now
        sps = (global_step - step_then) / max(now - then, 1e-9)
        eta = (self.total_steps - global_step) / max(sps, 1e-9)
        print(f"step {global_step}/{self.total_steps} | SPS {sps:.0f} | ETA {eta / 60:.1f} min | {details}")
