PYTHON ?= python3
# this Makefile's folder: every target runs there, so `make -C path` and `make -f path/Makefile` work from anywhere
ROOT := $(patsubst %/,%,$(dir $(abspath $(lastword $(MAKEFILE_LIST)))))

.PHONY: install install-fast demo test test-all figures figures-smoke bench bench-scale bench-huge bench-ooc bench-landmark-quality bench-quality bench-noise bench-noise-shapes bench-random check-bits bench-golden data data-synthetic data-faces data-lightstage bench-images bench-view bench-deform-motions bench-frames-page bench-startup bench-rerun bench-landmark-seeds docs bench-first-fit lint clean bench-outliers

# the package with every extra and the contributors' tools (tests, lint, docs), then (best effort) the fast
# sparse Cholesky, then every numba kernel compiled once (cached for every later process)
install:
	cd "$(ROOT)" && $(PYTHON) -m pip install -e ".[all,test,docs]"
	-@$(MAKE) --no-print-directory -C "$(ROOT)" install-fast
	cd "$(ROOT)" && $(PYTHON) -m sakecli compile

# CHOLMOD through scikit-sparse: needs SuiteSparse's headers (Debian: libsuitesparse-dev, as root), and runs on
# the system's BLAS: Debian's default is the reference BLAS (one thread, unoptimized), so OpenBLAS comes with it
# (libopenblas0-pthread; measured on 2 cores, 1M points: the factorization 151 s -> 45 s, `sake run` 351 s -> 214 s).
# Without CHOLMOD sakecli uses scipy's SuperLU: same results, slower factorizations on large n.
install-fast:
	@if command -v apt-get >/dev/null && [ "$$(id -u)" = 0 ]; then \
	  (dpkg -s libsuitesparse-dev libopenblas0-pthread >/dev/null 2>&1 || \
	   (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libsuitesparse-dev \
	    libopenblas0-pthread >/dev/null)) && \
	  ($(PYTHON) -c "import sksparse.cholmod" 2>/dev/null || $(PYTHON) -m pip install -q "scikit-sparse==0.4.16") && \
	  echo "fast path: CHOLMOD on OpenBLAS" || \
	  ($(PYTHON) -c "import sksparse.cholmod" 2>/dev/null && echo "fast path: CHOLMOD (OpenBLAS not installed)" || \
	   echo "fast path unavailable: using SuperLU"); \
	elif $(PYTHON) -c "import sksparse.cholmod" 2>/dev/null; then echo "fast path: CHOLMOD already available"; \
	else echo "fast path unavailable (needs apt-get as root for libsuitesparse-dev): using SuperLU"; fi

# install, then embed the built-in Swiss roll with the shipped demo config
demo: install
	cd "$(ROOT)" && sake run configs/demo_swiss_roll.yaml

test:
	cd "$(ROOT)" && $(PYTHON) -m pytest -q

# include the slow, marked tests
test-all:
	cd "$(ROOT)" && $(PYTHON) -m pytest -q -m "slow or not slow"

# every figure of the paper (Figs. 1 top, 2-15) with the peers beside SAKE -> figures/*.png, figures/summary.md
figures:
	cd "$(ROOT)" && $(PYTHON) -m paper.figures --out figures

# a few figures on small inputs (also run by tests/cli/test_figures.py)
figures-smoke:
	cd "$(ROOT)" && $(PYTHON) -m paper.figures --smoke --out figures/smoke

# speed and scale: SAKE per stage and end to end vs scikit-learn (n = 2k, 10k, 50k; SAKE alone 200k, 1M)
bench:
	cd "$(ROOT)" && $(PYTHON) benchmarks/bench_speed.py -o benchmarks/results/speed.md

# scale: sake run in landmark mode and with the full solve, 50k to 10M points (tens of minutes; not in CI)
bench-scale:
	cd "$(ROOT)" && $(PYTHON) benchmarks/bench_scale.py -o benchmarks/results/scale.md

# 100,000,000 points through sake run, from HDF5 then from Zarr (4 GB each in a temporary folder, about 20 minutes
# each; not in CI)
bench-huge:
	cd "$(ROOT)" && $(PYTHON) benchmarks/bench_scale.py --rows 100m 100m-zarr --timeout 2400 -o benchmarks/results/scale_huge.md

# out of core: peak RSS and placement rate of sake run (landmarks: auto) on 1e6 and 1e7 points in a .npy (not in CI)
bench-ooc:
	cd "$(ROOT)" && $(PYTHON) benchmarks/bench_ooc.py --n 1000000 10000000 -o benchmarks/results/out_of_core.md

# landmark mode (the count landmarks=auto picks) against the full solve on the quality table's datasets at 50,000 points
bench-landmark-quality:
	cd "$(ROOT)" && $(PYTHON) benchmarks/bench_landmark_quality.py -o benchmarks/results/landmark_quality.md

# quality: SAKE vs scikit-learn's manifold learners on every synthetic dataset of the paper
bench-quality:
	cd "$(ROOT)" && $(PYTHON) benchmarks/bench_quality.py -o benchmarks/results/quality.md

# noise: SAKE at its defaults on noisy rolls (Gaussian sigma 0.1-0.5, sparse) against Isomap and the clean roll's
# time, n = 2000 to 200,000 (Isomap at 2000 only: at 20,000 it takes 5 minutes a run; long; not in CI)
bench-noise:
	cd "$(ROOT)" && $(PYTHON) benchmarks/bench_noise.py --isomap-max-n 2000 -o benchmarks/results/noise.md

# noisy shapes bench-noise does not tune on (isotropic, heavy-tailed, a 3-manifold) against Isomap
bench-noise-shapes:
	cd "$(ROOT)" && $(PYTHON) benchmarks/bench_noise_shapes.py -o benchmarks/results/noise_shapes.md

# the Swiss roll with 0 / 3 / 10 % clutter and with Student t (nu = 2, 3) against Gaussian normal noise: SAKE's
# defaults (outliers found and left out) and outliers=keep against Isomap and LTSA, seeds 0-2; a few minutes
bench-outliers:
	cd "$(ROOT)" && $(PYTHON) benchmarks/bench_outliers.py -o benchmarks/results/outliers.md

# held out: SAKE at its defaults against Isomap and LTSA on 200 random manifolds (sheets, flat tori, 3-boxes; random
# density, noise, clutter) drawn from SEED (default: the time, printed); about an hour on 2 cores; not in CI
SEED ?=
bench-random:
	cd "$(ROOT)" && $(PYTHON) benchmarks/bench_random.py $(if $(SEED),--seed $(SEED)) --count 200 --jobs 2 -o benchmarks/results/random.md

# SAKE's affine_error on the quality and noise tables' cases against benchmarks/results/quality_golden.json: exit 1
# listing every case more than 20% worse
bench-golden:
	cd "$(ROOT)" && $(PYTHON) benchmarks/check_golden.py

# every shipped config, the estimator's cases and every deform config give the same bits as commit AGAINST
# (shrunk as the tests shrink them; FULL=1 as shipped): exit 1 listing each difference
check-bits:
	cd "$(ROOT)" && $(PYTHON) benchmarks/check_same_bits.py --against $(or $(AGAINST),HEAD) $(if $(FULL),--full)

# generated inputs: synthetic HDF5 files and the rendered image stand-ins (faces, light stage)
data: data-synthetic data-faces data-lightstage
data-synthetic:
	cd "$(ROOT)" && $(PYTHON) data_scripts/make_synthetic.py
data-faces:
	cd "$(ROOT)" && $(PYTHON) data_scripts/make_faces.py
data-lightstage:
	cd "$(ROOT)" && $(PYTHON) data_scripts/make_lightstage.py

# SAKE vs scikit-learn on the image stand-ins
bench-images: data-faces data-lightstage
	cd "$(ROOT)" && $(PYTHON) benchmarks/faces_compare.py --images data/faces --k 6 --K 36
	cd "$(ROOT)" && $(PYTHON) benchmarks/faces_compare.py --images data/lightstage --k 8 --K 16 --sklearn-k 6 8 10 12

# sake view: page size and readiness in headless Chromium at 100,000 and 1,000,000 points, and the faces view
bench-view:
	cd "$(ROOT)" && $(PYTHON) benchmarks/bench_view.py -o benchmarks/results/view.md

# the motion suite: a default Deformer against warm libigl ARAP-10/50/200 (pip install libigl), then the
# random motions again with another seed
bench-deform-motions:
	cd "$(ROOT)" && $(PYTHON) benchmarks/bench_deform_motions.py --seed 0 --out benchmarks/results/deform_motions.md
	cd "$(ROOT)" && $(PYTHON) benchmarks/bench_deform_motions.py --seed 1 --motions wander groups \
		--out benchmarks/results/deform_motions_seed1.md

# the size of the `sake view` page of 100 frames of the bunny
bench-frames-page:
	cd "$(ROOT)" && $(PYTHON) benchmarks/bench_frames_page.py --out benchmarks/results/frames_page.md

# start-up of the command line as a ratio to `python -c "import numpy"`
bench-startup:
	cd "$(ROOT)" && $(PYTHON) benchmarks/bench_startup.py -o benchmarks/results/startup.md

# landmark accuracy at 1,000,000 points: two samplers, five seeds each
bench-landmark-seeds:
	cd "$(ROOT)" && $(PYTHON) benchmarks/bench_landmark_seeds.py 1000000 5

# a rerun of a finished 200,000-point run (every stage fresh) against `sake --help`
bench-rerun:
	cd "$(ROOT)" && $(PYTHON) benchmarks/bench_rerun.py 200000 3

# the documentation site, offline, warnings as errors, the gallery's examples executed -> docs/_build/html
# (needs the docs tools: pip install -e ".[docs]")
docs:
	@cd "$(ROOT)" && $(PYTHON) -c "import sphinx, pydata_sphinx_theme, numpydoc, sphinx_click, sphinx_gallery, myst_parser, matplotlib" 2>/dev/null || \
	  { echo 'make docs needs the docs tools: pip install -e ".[docs]"' >&2; exit 2; }
	cd "$(ROOT)" && $(PYTHON) -m sphinx -b html -W --keep-going docs docs/_build/html

# the first SAKE().fit after `sake compile` on an empty numba cache, against the same fit in the next process
bench-first-fit:
	cd "$(ROOT)" && $(PYTHON) benchmarks/bench_first_fit.py -o benchmarks/results/first_fit.md

# ruff's lint and format check (as .ci/run)
lint:
	cd "$(ROOT)" && $(PYTHON) -m ruff check . && $(PYTHON) -m ruff format --check .

clean:
	cd "$(ROOT)" && rm -rf runs
