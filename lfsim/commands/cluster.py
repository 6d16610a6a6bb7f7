"""``lfsim cluster lightfield``: the light field rendered sort-first over MPI (SPEC §5 "Cluster").

Run it under ``mpiexec``; rank 0 is the front end, every other rank a render node::

    mpiexec -disable-auto-cleanup -n 5 lfsim cluster lightfield STORE --display small -o VIEWS.exr

(``-disable-auto-cleanup`` is MPICH Hydra's: it lets the front end name a rank that dies; without
it Hydra kills every rank at once.) The EXR is the one ``lfsim lightfield`` writes (identical
images); ``--json`` prints the run's summary on stdout, ``--stats`` writes it with the per-rank records (bricks, loads, samples, leaf visits, render,
busy and idle time). One rank per GPU where several are present (``CUDA_VISIBLE_DEVICES`` from
the local rank), CPU ranks otherwise.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

from ..errors import LfsimError


def add_parser(sub) -> None:
    from ._args import (add_overrides, add_placement_options, display_help, renamed, size,
                        tf_help)
    from .lightfield import CPU_PIXELS

    c = sub.add_parser("cluster", help="render over MPI: front end + render ranks (mpiexec)",
                       description=__doc__.splitlines()[0])
    csub = c.add_subparsers(dest="cluster_command", required=True)
    p = csub.add_parser("lightfield", help="the light field, sort-first over MPI ranks",
                        description="Rank 0 (front end) assigns projectors to the render ranks, "
                        "gathers their images and writes one multi-part EXR.")
    p.add_argument("store")
    p.add_argument("--display", required=True, help=display_help())
    p.add_argument("-o", "--output", required=True,
                   help="multi-part EXR to write (VIEWS.exr; its folder must exist)")
    p.add_argument("--h", type=float, default=None, dest="h",
                   help="Eq. 1 multi-view factor in [0, 1] (default: the display's)")
    renamed(p, "--projector-size", "--size", type=size, default=None,
            help="pixels per projector image (default: the display's projector resolution on "
            f"CUDA; on the CPU scaled down to at most {CPU_PIXELS} pixels, e.g. 200x150 for "
            "800x600)")
    p.add_argument("--tf", default=None, help=tf_help("moderately_opaque"))
    add_overrides(p, "display", "tf")
    p.add_argument("--strategy", choices=("block", "interleaved", "dynamic"), default="block",
                   help="projector assignment (lfsim.cluster.assign; default: block, the seed's)")
    p.add_argument("--json", action="store_true",
                   help="print the run's summary (the --stats record without per-rank detail) "
                   "as JSON on stdout")
    p.add_argument("--stats", help="write per-rank stats to this JSON file")
    p.add_argument("--half", action="store_true", help="store half floats in the EXR")
    add_placement_options(p)
    g = p.add_argument_group("renderer")
    g.add_argument("--frames", type=int, default=0, help="renderer frames (0: until converged)")
    g.add_argument("--voxels-per-pixel", type=float, default=1.0,
                   help="finest-level voxels per s(z) (level-of-detail target)")
    g.add_argument("--cache-mb", type=float, default=600.0, help="brick cache budget per rank, MiB")
    g.add_argument("--no-culling", action="store_true", help="ignore visibility feedback")
    g = p.add_argument_group("cluster")
    g.add_argument("--rank-timeout", type=float, default=600.0,
                   help="seconds a frame may take before silent ranks count as hung")
    g.add_argument("--ranks", type=int, default=None,
                   help="start the job itself with this many render ranks (mpiexec -n RANKS+1) "
                   "and supervise it: a dead rank is always named (lfsim.cluster.launch)")
    p.set_defaults(run=run)


# old spelling -> new, so the supervised ranks warn nowhere (the supervisor already did)
_RENAMED = {"--size": "--projector-size", "--scale": "--model-size"}


def _without_ranks(argv: list[str]) -> list[str]:
    """The command line again, minus ``--ranks N`` / ``--ranks=N`` (the ranks run the job), with
    deprecated spellings replaced by the new ones (same values)."""
    out, skip = [], False
    for a in argv:
        name, eq, value = a.partition("=")
        if skip:
            skip = False
        elif a == "--ranks":
            skip = True
        elif name != "--ranks":
            out.append(_RENAMED.get(name, name) + eq + value)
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


def check(args) -> None:
    """The command line's checks that need no file read: output paths and numbers. Run before
    any MPI work (by the supervisor of ``--ranks``, else by rank 0 before the ranks start)."""
    from ._args import check_light_field_numbers, check_output

    for flag, path, suffixes in (("-o", args.output, (".exr",)),
                                 ("--stats", args.stats, (".json",))):
        check_output(flag, path, suffixes)
    check_light_field_numbers(args, {"--cache-mb": args.cache_mb,
                                     "--rank-timeout": args.rank_timeout,
                                     "--voxels-per-pixel": args.voxels_per_pixel})


def run(args) -> int:
    if args.ranks is not None:                              # launch and supervise the job
        check(args)                                          # before mpiexec starts
        from ..cluster.launch import supervise

        return supervise(_without_ranks(sys.argv[1:]), args.ranks)
    from ..cluster.front import block_rank_death_signal, node_on_death, watch_rank_deaths

    block_rank_death_signal()                                # before MPI starts any thread
    MPI = _mpi()
    comm = MPI.COMM_WORLD
    if comm.Get_size() < 2:
        check(args)                                          # a bad path is named first
        raise LfsimError("lfsim cluster needs a front end and at least one render rank: run it "
                         "as 'mpiexec -n 3 lfsim cluster lightfield ...'")
    if comm.Get_rank() == 0:
        try:
            check(args)                                      # before the ranks do any work
        except LfsimError as e:
            _abort(comm, e)
    pin_gpu(comm)
    if comm.Get_rank() != 0:
        from ..cluster.node import serve

        watch_rank_deaths(node_on_death)
        return serve(comm)
    try:
        return _front(comm, args)
    except LfsimError as e:                                  # a refusal or a failed rank
        _abort(comm, e)
    return 2


def _abort(comm, e: LfsimError) -> None:
    """Rank 0's error: one line on stderr (and in the supervisor's status), then every rank ends."""
    from ..cluster.front import note_status

    note_status(error=str(e))
    print(f"lfsim: error: {e}", file=sys.stderr, flush=True)
    # Abort tears the job down at once; Hydra's proxy may not yet have forwarded the line above
    # (seen under load: an empty stderr). Half a second lets it through; nothing waits on us.
    time.sleep(0.5)
    comm.Abort(getattr(e, "status", 2))                      # ends every rank: nobody waits


def _front(comm, args) -> int:
    from ..cluster.run import Job, still

    job = Job.from_args(args, n_nodes=comm.Get_size() - 1)
    still(comm, job, args)                                   # prints the summary (--json: JSON)
    return 0
