#!/usr/bin/env bash
# Every benchmark on a GPU machine in one call (the device tool's machine starts bare and is given
# back 30 s after a call, so the 4K³ store is built here, from the bundled 256³ base, each time).
#   bash benchmarks/gpu_suite.sh [stage ...]   stages: stores render_small render kernel lightfield observer illustrative profile fidelity study sequence tests
# Results: JSON files in $OUT (or gpu_out/). Each stage has its own time limit.
#
# Set-up here, once (all git-ignored; carry .device .whl .gpu):
#   ../shared/tools/device-bundle --deps mitsuba==3.9.1 drjit==1.5.0 tensorstore zarr crc32c tqdm \
#     OpenEXR  -> .device/bundle.tar.xz; to stay under the carry limit, unpack it, drop Mitsuba's
#     unused variants (*_mono*, *_spectral*, *polarized*) and repack with xz -9;
#   flip-evaluator and the Dask wheels the image lacks (dask distributed partd locket tblib tornado
#   zict; cp312) in .whl/ (pip download -d .whl); the image has pytest, hypothesis, xarray;
#   small volumes (npy + info.json) in .gpu/volumes for the CUDA test run.
# On the device:
#   mkdir -p /tmp/site && tar -xJf .device/bundle.tar.xz -C /tmp/site &&
#   python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl/*.whl &&
#   export PYTHONPATH=/tmp/site:$PWD && OUT=$OUT bash benchmarks/gpu_suite.sh stores render tests
set -uo pipefail
cd "$(dirname "$0")/.."
out=${OUT:-gpu_out}
mkdir -p "$out"
export LFSIM_BACKEND=${LFSIM_BACKEND:-cuda} PYTHONUNBUFFERED=1
py=${PYTHON:-python3}
stages=${*:-stores render_small render kernel lightfield observer illustrative}
base=data/embryo/embryo.slc
small=/tmp/lfsim_embryo.lfs zoom=/tmp/lfsim_zoom16.lfs

stage() {  # stage NAME SECONDS CMD...: run, keep stdout as NAME.json, the tail of stderr in stderr.log
  local name=$1 limit=$2; shift 2
  local t0=$SECONDS
  echo "== $name" >> "$out/stderr.log"
  timeout "$limit" "$@" > "$out/$name.json" 2> >(tail -c 20000 >> "$out/stderr.log")
  echo "$name: rc=$? in $((SECONDS - t0)) s" | tee -a "$out/stages.log"
}

for s in $stages; do
  case $s in
    stores)   # kept while the machine stays warm between calls
      grep -qs '"manifest"' $small/lfsim/zarr.json ||
        stage store_256 120 $py -m lfsim.cli preprocess $base -o $small --empty-below 12 --json --force
      grep -qs '"manifest"' $zoom/lfsim/zarr.json ||
        stage store_zoom16 ${ZOOM_LIMIT:-480} $py -m lfsim.cli preprocess $base -o $zoom --zoom 16 --empty-below 12 \
          --no-level0 --json --force ;;
    render_small)
      stage render_small 300 $py benchmarks/render.py --store $small --repeats 10 --compare-atlas ;;
    render)
      stage render_zoom16 400 $py benchmarks/render.py --store $zoom --repeats 10 ;;
    profile)
      stage render_profile 300 $py benchmarks/render_profile.py --store $zoom ;;
    kernel)
      stage render_kernel 200 $py benchmarks/render_kernel.py ;;
    lightfield)
      stage lightfield 300 $py benchmarks/lightfield.py --store $zoom --full --single 0,35,71 \
        --repeat 10 --dense-level 3 ;;
    observer)
      stage observer 200 $py benchmarks/observer.py --repeats 10 --batch 16 ;;
    illustrative)
      stage illustrative 300 $py benchmarks/illustrative.py --store $zoom ;;
    fidelity) # issue 10 on CUDA: Mitsuba vs analytic through the mirrors, FOV, coverage, rays;
              # then the cost of per-pixel mirror splitting at the display's full size
      LFSIM_SHARED_VOLUMES=${LFSIM_SHARED_VOLUMES:-$PWD/.gpu/volumes} \
        stage pytest_cuda_fidelity 300 $py -m pytest -q -p no:cacheprovider -o addopts="" \
          tests/observer/test_scene.py tests/observer/test_analytic.py tests/observer/test_fov.py \
          tests/observer/test_diffuser.py tests/display_model/test_coverage.py \
          tests/display_model/test_rays.py tests/display_model/test_projectors.py tests/test_backend.py
      stage mirror_split 200 $py benchmarks/mirror_split.py --backend cuda --volume headsq --size 800x600 \
        --image 800x600 --eye 1920x1080 --mitsuba-eye 1920x1080 --repeats 10 ;;
    study)    # issue 13: configurations per minute at the display's full size (target >= 20/min)
      stage study_full ${STUDY_LIMIT:-400} $py benchmarks/study.py --size full --modes loop,study-1 --repeats 1 ;;
    sequence) # issue 15: inspection sequence on the 4K³ store, desktop 1024x576 and the full light field
      stage sequence ${SEQUENCE_LIMIT:-400} $py benchmarks/sequence.py --store $zoom --size 1024x576 \
        --lf-size 800x600 --lf-views all --frames 120 --rss-frames 0 --overlap ;;
    tests)    # the CUDA run of the kernel tests (pytest wheels in .whl, small volumes in .gpu)
      LFSIM_SHARED_VOLUMES=${LFSIM_SHARED_VOLUMES:-$PWD/.gpu/volumes} \
        # (display_model and sequence need trimesh, nibabel, PyAV and pyvista: not in the image)
        stage pytest_cuda 400 $py -m pytest -q -p no:cacheprovider tests/observer tests/renderer ;;
    *) echo "unknown stage $s" >&2 ;;
  esac
done
