"""``lfsim cluster lightfield``: the light field rendered sort-first over MPI (SPEC §5 "Cluster").

Run it under ``mpiexec``; rank 0 is the front end, every other rank a render node::

    mpiexec -disable-auto-cleanup -n 5 lfsim cluster lightfield STORE --display small -o VIEWS.exr

(``-disable-auto-cleanup`` is MPICH Hydra's: it lets the front end name a rank that dies; without
it Hydra kills every rank at once.) The EXR is the one ``lfsim lightfield`` writes (identical
images); ``--stats`` adds the per-rank records (bricks, loads, samples, leaf visits, render,
busy and idle time). One rank per GPU where several are present (``CUDA_VISIBLE_DEVICES`` from
the local rank), CPU ranks otherwise.
"""

from __future__ import annotations

import os
import subprocess
import sys

from ..errors import LfsimError


def add_parser(sub) -> None:
    from ._args import size, triple

    c = sub.add_parser("cluster", help="render over MPI: front end + render ranks (mpiexec)",
                       description=__doc__.splitlines()[0])
    csub = c.add_subparsers(dest="cluster_command", required=True)
    p = csub.add_parser("lightfield", help="the light field, sort-first over MPI ranks",
                        description="Rank 0 (front end) assigns projectors to the render ranks, "
                        "gathers their images and writes one multi-part EXR.")
    p.add_argument("store")
    p.add_argument("--display", required=True, help="display preset or TOML file")
    p.add_argument("-o", "--output", required=True, help="multi-part EXR to write (VIEWS.exr)")
    p.add_argument("--h", type=float, default=None, dest="h", help="Eq. 1 factor h in [0, 1]")
    p.add_argument("--size", type=size, default=None, help="WIDTHxHEIGHT per projector")
    p.add_argument("--tf", default="moderately_opaque", help="transfer function preset or TOML")
    p.add_argument("--strategy", choices=("block", "interleaved", "dynamic"), default="block",
                   help="projector assignment (lfsim.cluster.assign; default the seed's blocks)")
    p.add_argument("--stats", help="write per-rank stats to this JSON file")
    p.add_argument("--half", action="store_true", help="store half floats in the EXR")
    p.add_argument("--position", type=triple(float), default=(0.0, 0.0, 0.0))
    p.add_argument("--rotation", type=triple(float), default=(0.0, 0.0, 0.0))
    p.add_argument("--scale", type=float, default=None)
    p.add_argument("--frames", type=int, default=0, help="renderer frames (0: until converged)")
    p.add_argument("--voxels-per-pixel", type=float, default=1.0)
    p.add_argument("--cache-mb", type=float, default=600.0)
    p.add_argument("--no-culling", action="store_true")
    p.add_argument("--rank-timeout", type=float, default=600.0,
                   help="seconds a frame may take before silent ranks count as hung")
    p.add_argument("--ranks", type=int, default=None,
                   help="start the job itself with this many render ranks (mpiexec -n RANKS+1) "
                   "and supervise it: a dead rank is always named (lfsim.cluster.launch)")
    p.set_defaults(run=run)


def _without_ranks(argv: list[str]) -> list[str]:
    """The command line again, minus ``--ranks N`` / ``--ranks=N`` (the ranks run the job)."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a == "--ranks":
            skip = True
        elif not a.startswith("--ranks="):
            out.append(a)
    return out


def _mpi():
    try:
        from mpi4py import MPI
    except ImportError as e:
        raise LfsimError(f"lfsim cluster needs mpi4py and an MPI ({e}); install them with "
                         "'pip install mpich mpi4py'") from None
    return MPI


def pin_gpu(comm) -> None:
    """One GPU per render rank of a host: ``CUDA_VISIBLE_DEVICES`` = local render index mod the
    host's GPU count (``LFSIM_CLUSTER_GPUS`` or ``nvidia-smi -L``); unchanged when set already,
    on the LLVM backend, or without GPUs. Must run before Dr.Jit starts."""
    if "CUDA_VISIBLE_DEVICES" in os.environ or os.environ.get("LFSIM_BACKEND") == "llvm":
        return
    n = os.environ.get("LFSIM_CLUSTER_GPUS")
    if n is None:
        try:
            out = subprocess.run(["nvidia-smi", "-L"], capture_output=True, text=True, timeout=10)
            n = sum(line.startswith("GPU ") for line in out.stdout.splitlines())
        except (OSError, subprocess.SubprocessError):
            n = 0
    local = comm.Split_type(comm.COMM_TYPE_SHARED)
    ranks = local.allgather(comm.Get_rank())               # world ranks on this host
    local.Free()
    render = [r for r in ranks if r != 0]
    if int(n) > 0 and comm.Get_rank() in render:
        os.environ["CUDA_VISIBLE_DEVICES"] = str(render.index(comm.Get_rank()) % int(n))


def run(args) -> int:
    if args.ranks is not None:                              # launch and supervise the job
        from ..cluster.launch import supervise

        return supervise(_without_ranks(sys.argv[1:]), args.ranks)
    from ..cluster.front import block_rank_death_signal, node_on_death, watch_rank_deaths

    block_rank_death_signal()                                # before MPI starts any thread
    MPI = _mpi()
    comm = MPI.COMM_WORLD
    if comm.Get_size() < 2:
        raise LfsimError("lfsim cluster needs a front end and at least one render rank: run it "
                         "as 'mpiexec -n 3 lfsim cluster lightfield ...'")
    pin_gpu(comm)
    if comm.Get_rank() != 0:
        from ..cluster.node import serve

        watch_rank_deaths(node_on_death)
        return serve(comm)
    try:
        return _front(comm, args)
    except LfsimError as e:                                  # a refusal or a failed rank
        from ..cluster.front import note_status

        note_status(error=str(e))
        print(f"lfsim: error: {e}", file=sys.stderr, flush=True)
        comm.Abort(getattr(e, "status", 2))                  # ends every rank: nobody waits
    return 2


def _front(comm, args) -> int:
    from ..cluster.run import Job, still

    job = Job.from_args(args, n_nodes=comm.Get_size() - 1)
    return still(comm, job, args)
