# Two commands a newcomer needs: `make demo` and `make test`. Both set everything up first.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install demo test test-slow lint bench bench-throughput bench-report bench-attacks bench-verify mutation mutation-hand clean

install: $(STAMP)

# torch is pinned to the CPU wheel on this project's machines (an unpinned torch pulls a CUDA
# build of several GB); the library itself only asks for torch>=2.2. auto_LiRPA 0.3 declares
# torch<1.13, so it goes in without its declared deps, plus the ones it really needs; pip would
# then report that stale pin as a "dependency conflict" on every later install, which reads like
# a failure but is not (common/lirpa_compat.py patches the three real breaks, tests check the
# bounds), so those installs pass --no-warn-conflicts.
$(STAMP): pyproject.toml Makefile
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q --no-deps --no-warn-conflicts auto-lirpa==0.3
	$(PY) -m pip install -q --no-warn-conflicts appdirs packaging pyyaml tqdm
	$(PY) -m pip install -q --no-warn-conflicts -e '.[dev]'
	# the optional Ray backend (certify sweep/evaluate/compare --backend ray): its test is skipped,
	# with the reason printed, where it cannot be installed
	$(PY) -m pip install -q --no-warn-conflicts -e '.[ray]' || echo "ray extra not installed: the Ray backend test will be skipped"
	# Stable-Baselines3 and MuJoCo (certify evaluate/attack/report --env; tests/test_sb3_zip.py):
	# their tests are skipped, with the reason printed, where they cannot be installed
	$(PY) -m pip install -q --no-warn-conflicts -e '.[sb3]' || echo "sb3 extra not installed: the SB3 tests will be skipped"
	# rliable, the reference implementation of the multi-seed statistics (tests only): its metrics
	# module needs numpy and scipy alone, so it goes in without its plotting and bootstrap deps
	$(PY) -m pip install -q --no-deps --no-warn-conflicts rliable==1.2.0 || echo "rliable not installed: its reference tests will be skipped"
	# confseq, the reference implementation the betting bounds are tested against (tests only): its
	# sdist compiles C++ against Boost's headers and pins a pybind11 too old for Python 3.11, so it is
	# built without isolation against a current pybind11; where it cannot be built, its tests are
	# skipped with the reason printed
	( dpkg -s libboost-dev >/dev/null 2>&1 || apt-get install -y -qq libboost-dev >/dev/null 2>&1 || \
	  (apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq libboost-dev >/dev/null 2>&1) ) && \
	$(PY) -m pip install -q --no-warn-conflicts scikit-build pybind11 multiprocess && \
	$(PY) -m pip install -q --no-warn-conflicts --no-build-isolation --no-deps confseq==0.0.11 || \
	echo "confseq not installed: the reference tests of the betting bounds will be skipped"
	touch $(STAMP)

# The main job on the shipped default policy: the certificate report, every section of it, at a
# demo budget (20 episodes per condition, 200 population and 400 smoothed episodes: wider bounds;
# 146 CPU-seconds, 2.5 minutes, on 2 cores). `certify report` without these flags runs the full budget
# (100 / 2000 / 4000: 428 CPU-seconds).
demo: install
	$(VENV)/bin/certify report --episodes 20 --population-episodes 200 --smoothing-episodes 400 --out report

test: install
	$(PY) -m pytest -q -m "not slow" -n 2

# the slow suites; headless Chromium for the report's browser check (tests/test_report.py), which
# is skipped, with the reason printed, where apt-get cannot install it
test-slow: install
	@command -v chromium >/dev/null 2>&1 || apt-get install -y -qq chromium >/dev/null 2>&1 || \
	  (apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq chromium >/dev/null 2>&1) || \
	  echo "chromium not installed: the report's browser check will be skipped"
	$(PY) -m pytest -q -m slow -n 2

# Mutation testing of the soundness-critical modules against their pin tests (cosmic-ray; a
# pre-release step, about 25 minutes on 2 cores: see docs/MUTATION.md)
mutation: install
	$(PY) -m pip install -q --no-warn-conflicts -e '.[mutation]'
	$(PY) mutation/run.py

mutation-hand: install
	$(PY) mutation/hand.py

lint: install
	$(VENV)/bin/ruff check .

# The benches, grouped by what they measure (each prints its figure and a ratio against a baseline
# measured in the same run; docs/PERFORMANCE.md, ATTACKS.md, VERIFY.md carry their dated figures).
# `make bench` runs every group: hours on 2 cores (the verify and attack groups dominate).
BENCH_THROUGHPUT = env_throughput.py "evaluate_throughput.py --attack dynamic" w1_speed.py lipsdp_time.py \
	monitor_cost.py monitor_calibration.py "sweep_throughput.py --ray"
BENCH_REPORT = report_time.py foreign_report.py population_coverage.py smoothing_sequence_row.py smoothing_price.py
BENCH_ATTACKS = attack_restarts.py learned_attacks.py learned_spoofer.py gnss_sequence_search.py gnss_gradient.py fallback_margin.py
BENCH_VERIFY = verify_time.py verify_scaling.py verify_encounter.py verify_threats.py verify_jobs.py verify_bracket.py \
	verify_overestimation.py verify_regimes.py verify_remainder_oracle.py verify_float64_margin.py verifiable_width.py

bench: bench-throughput bench-report bench-attacks bench-verify

bench-throughput: install  # the primitives' speed: env steps, evaluation, W1, LipSDP, the monitor, the sweep
	@for b in $(BENCH_THROUGHPUT); do echo "== bench/$$b"; $(PY) bench/$$b || exit 1; done

bench-report: install  # what a report costs, and its population bounds' coverage
	@for b in $(BENCH_REPORT); do echo "== bench/$$b"; $(PY) bench/$$b || exit 1; done

bench-attacks: install  # each attack's strength against its effort (restarts, training, flights)
	@for b in $(BENCH_ATTACKS); do echo "== bench/$$b"; $(PY) bench/$$b || exit 1; done

bench-verify: install  # certify verify: horizons, threats, jobs, where the tube is lost, the float margin
	@for b in $(BENCH_VERIFY); do echo "== bench/$$b"; $(PY) bench/$$b || exit 1; done

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis
