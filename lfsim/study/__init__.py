"""Studies: sweep display and rendering parameters, predict many observers, gather the metrics.

``lfsim study STUDY.toml -o DIR [--scheduler ADDRESS] [--workers N] [--resume] [--check]``

The data flow, one module per step::

    STUDY.toml ──spec.py──► StudySpec (frozen, validated: nothing runs on bad input)
        ──axes.py──► the configurations (crossed / zipped axes, ranges)
        ──observers.py──► the eyes (grid, list or seeded population)
        ──runner.py──► one Dask task per configuration (tasks.py): render the light field once,
                       predict every eye, run the metrics ──► a small result record
        ──runner.py──► region write into DIR/results.zarr (xarray) + done mask; results.csv
        ──checks.py──► thresholds / golden references ──► junit.xml, exit status 1 on failure
        ──report.py──► write_report(dataset, study, out_dir) (the report engineer's module)

(a) The study TOML
------------------
Every table below rejects unknown keys (a one-line :class:`~lfsim.errors.LfsimError` naming the
key and the accepted ones). Paths are relative to the TOML file::

    name = "ci_small"                      # label (default: the file's stem)

    [volume]
    store = "embryo.zarr"                  # a brick store (lfsim preprocess output), or
    source = "../../data/embryo/embryo.slc"  # a volume file, built into DIR/volume.zarr first
    brick = 16                             # brick edge for `source` (default 32)
    tf = "moderately_opaque"               # transfer function: preset name or TOML file
    [volume.placement]                     # optional; default Placement.fit (fill the workspace)
    position = [0.0, 0.0, 0.0]             # model centre, display metres
    rotation_deg = [0.0, 0.0, 0.0]
    scale = 0.5                            # longest model side, metres

    [display]
    preset = "small"                       # or  file = "my_display.toml"  (exactly one)
    [display.set]                          # optional: Display TOML keys replaced in the base
    "projectors.resolution" = [32, 24]

    [render]                               # optional (defaults shown)
    resolution = [32, 24]                  # projector images rendered (default the display's)
    max_frames = 50                        # converge() frame cap
    voxels_per_pixel = 1.0
    step = 1.0
    cache_mb = 600.0
    lod = "isotropic"

    [sweep]                                # the swept axes; every axis here is crossed
    "observer.h" = [0.5, 1.0]              # a list ...
    "screen.angular_accuracy_deg" = {start = 10.0, stop = 20.0, num = 3}   # ... or a range
                                           # (num: linspace with both ends; or step: start,
                                           #  start+step, ... <= stop)
    [[sweep.zip]]                          # a group of axes zipped together (equal lengths),
    name = "design"                        # one dimension, crossed with the rest
    "projectors.count" = [4, 8]
    "screen.angular_accuracy_deg" = [20.0, 12.0]

    [observers]
    kind = "grid"                          # "grid" | "list" | "population"
    x = [-0.2, 0.0, 0.2]                   # grid: x, y (height), z (distance), lists or ranges,
    y = 0.1                                #   crossed; a number is a one-value axis
    z = {start = 1.6, stop = 2.4, num = 2}
    # list:        positions = [[x, y, z], ...]
    # population:  count = 25, seed = 1, and per quantity a number (constant), [lo, hi]
    #              (uniform) or {mean, std} (normal): x, y (height), z (distance), ipd, pupil
    resolution = [48, 27]                  # eye image (W, H) pixels
    fov_x_deg = 40.0                       # horizontal, optional; default: just fits the screen
    binocular = false                      # true: each observer is an EyePair (eye = left, right)
    ipd = 0.063                            # interocular distance (m), grid/list
    pupil = 0.0                            # pupil diameter (m); > 0 models a thin-lens Eye
    pupil_samples = 8                      # pinholes on the pupil (observer.eye.Eye.samples)

    metrics = ["psnr", "ssim", "flip", "breakdown"]   # names in the metric registry (c)

    [[checks]]                             # optional; held by `--check`
    metric = "psnr"                        # a dataset variable
    min = 20.0                             # and/or  max = ...
    over = "all"                           # "all": every eye of every configuration must pass;
                                           # "mean": the mean over observers and eyes, per config
    [golden]                               # optional golden reference (checked by --check)
    file = "ci_small_golden.csv"           # a results.csv of an earlier run
    sha256 = "..."                         # its content digest: a changed file is an error
    metrics = ["psnr", "ssim"]
    atol = {psnr = 0.5, ssim = 0.01}

Swept keys: the Display TOML keys ``screen.*``, ``projectors.*`` (``projectors.count`` derives
the layout in code: split layouts as :meth:`Display.design`, whole-screen rows re-spaced to the
presets' rule ``d = (W + 2 D tan(FOV/2)) / N`` with ``Phi`` from
:func:`~lfsim.display_model.display.angular_accuracy_for_pitch` unless those keys are swept or
set too), ``observer.*`` (V and ``h``); ``diffuser.vertical_fwhm_deg``,
``diffuser.horizontal_fwhm_deg`` (default ``Phi``), ``diffuser.profile``; ``tf``;
``placement.position``, ``placement.rotation_deg``, ``placement.scale``, ``placement.z`` (the
model centre's depth); ``render.voxels_per_pixel``. An empty axis, an unknown key, zipped axes
of unequal lengths, or a configuration that is not a valid display (every one is built before
anything runs) is a one-line error, exit status 2, and DIR is not created.

(b) The result Dataset (``DIR/results.zarr``, xarray)
-----------------------------------------------------
Dimensions, in this order: one per crossed axis (named by the key with ``.`` -> ``_``:
``observer_h``, ``projectors_count``, ``tf``, ...), one per zip group (its ``name``, default
``zip0``, ``zip1``...; its axes are coordinates along it, named the same way), then
``observer`` and ``eye``. Configuration dimensions are the ones before ``observer``
(``ds.attrs['config_dims']``); task ``k`` is the C-order flat index over them.

Coordinates: every axis value (list-valued ones, such as a resolution, as the JSON text
``"[64, 48]"``); ``observer`` (0..n-1) with ``position_x``, ``position_y``, ``position_z``
(observer centre, m), ``ipd`` (m), ``pupil`` (m) along it; ``eye`` (``"centre"`` or
``"left"``, ``"right"``) and ``eye_x``, ``eye_y``, ``eye_z`` on ``(observer, eye)``.

Variables (float64, NaN where not computed, e.g. an ideal view that is black):

* ``psnr`` (dB), ``ssim``, ``flip`` (at the eye's pixels per degree, ``flip_ppd``) on
  ``(*config, observer, eye)``: :func:`lfsim.observer.quality.eye_metrics`, the one metric path;
* ``breakdown``: ``mse``, ``share_geometric``, ``share_spatial``, ``share_angular``,
  ``share_coverage`` (shares of the MSE that sum to it), on ``(*config, observer, eye)``:
  :func:`lfsim.observer.breakdown.error_breakdown`;
* plug-in metrics' outputs (c);
* ``done`` (bool, ``config``): the task's results are written (the resume mask);
* ``frames``, ``render_seconds``, ``task_seconds`` on ``config``: what each task cost
  (``lfsim.study.runner.TIMINGS``). These are the only values that differ between two runs of
  one study (``frames`` is fewer where a worker's renderer was converged for a similar display).

Attributes: ``study`` (the study as JSON), ``study_digest`` (sha256 of it less name, checks
and golden: ``--resume`` refuses another study, but re-checks this one against new
thresholds), ``config_dims`` (list), ``metrics`` (list), ``store_digest``, ``lfsim_version``,
``backend``.
``results.csv``: one row per (configuration, observer, eye) with every coordinate and variable
(``ds.to_dataframe()``). DIR also holds ``study.toml`` (a copy) and with ``--check``
``junit.xml``.

(c) Metric plug-ins
-------------------
``register_metric(name, fn, *, outputs=(name,), per="eye")`` adds ``fn`` to the registry
(:mod:`.metrics`); a study names it in ``metrics``. ``fn(context: MetricContext) -> dict`` is
called once per configuration, in the worker, after the light field, the predicted and the ideal
views exist; it returns one entry per name in ``outputs``: with ``per="eye"`` an array
``(n_observers, n_eyes)``, with ``per="observer"`` ``(n_observers,)``, with ``per="config"`` a
float. :class:`MetricContext` (see :mod:`.metrics`) holds ``spec``, ``config`` (this
configuration's axis values, key -> value), ``display``, ``placement``, ``tf``, ``store``,
``renderer`` (the :class:`~lfsim.display_model.lightfield.LightFieldRenderer`; its
``.renderer`` renders ideal views), ``images`` (projector images ``(N, H, W, 4)``), ``diffuser``,
``observers`` (:class:`.observers.Observers`), ``eyes`` (``n_observers`` lists of
:class:`~lfsim.observer.eye.Eye`), ``cameras`` (``n_observers`` lists of their centre
:class:`~lfsim.observer.eye.EyeCamera` s), ``predicted`` and ``ideal`` (perceived and ideal views,
``(n_observers, n_eyes, H, W, 3)``) and ``scratch`` (a dict shared by the metrics of one task).
Built in: ``psnr``, ``ssim``, ``flip`` (and ``flip_ppd``), ``breakdown``.
A plug-in module registers on import; a study lists such modules in ``plugins = ["mod.name"]``
(imported in the parent and in every worker before anything runs).

(d) The report hook
-------------------
After the last task, the runner calls ``lfsim.study.report.write_report(dataset, study, out_dir)``
(``dataset``: the final xarray Dataset, ``study``: the :class:`StudySpec`, ``out_dir``: a
``pathlib.Path``) if that module imports; until it exists nothing more is written.

Execution: Dask distributed. By default a ``LocalCluster`` of ``--workers`` processes with one
thread each (default: the CPU count on LLVM, 1 on CUDA; ``--workers 0``: one worker thread in
this process, for tests and debugging); ``--scheduler tcp://HOST:PORT`` uses a
running cluster (on Slurm, start one with dask-jobqueue's ``SLURMCluster`` and pass its
``scheduler_address``; on several GPUs, one worker per GPU, e.g. dask-cuda's
``LocalCUDACluster``, since the local default on CUDA is one worker). Each worker keeps one
light-field renderer per volume (store and render settings) and re-targets it to each
configuration's display, placement and transfer function, so the working set is not rebuilt
from the root when only the display, ``h`` or the observers change (a re-targeted renderer
converges to the images a fresh one renders: ``tests/study/test_tasks.py``).
``--max-tasks N`` stops after N configurations (continue with ``--resume``); ``--no-report``
skips the report hook. ``run_task(spec, k, backend_name)`` runs configuration ``k`` in this
process without Dask or Zarr (a :class:`~.tasks.TaskResult`; ``spec.store`` must be built) and
``close_renderers()`` ends the renderers it kept: the task body alone, for benchmarks and
debugging.
"""

from .metrics import MetricContext, Metric, metric_names, register_metric

__all__ = ["MetricContext", "Metric", "metric_names", "register_metric", "StudySpec",
           "load_study", "run_study", "run_task", "close_renderers"]


def __getattr__(name):
    # the spec and the runner import Dask/xarray: load them only when asked for
    if name in ("StudySpec", "load_study"):
        from . import spec
        return getattr(spec, name)
    if name == "run_study":
        from . import runner
        return runner.run_study
    if name in ("run_task", "close_renderers"):    # one task without Dask (benchmarks, debugging)
        from . import tasks
        return getattr(tasks, name)
    raise AttributeError(name)
