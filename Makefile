# ibc-jax: every target installs what it needs into .venv first.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
export TF_CPP_MIN_LOG_LEVEL ?= 2
export TF_ENABLE_ONEDNN_OPTS ?= 0
export PYTHONUNBUFFERED := 1
# Test processes (pytest-xdist, one test file each at a time): the usable cores, at most 4 (each
# holds its own JAX and compiles on its own; XLA splits every op over the cores anyway).
TEST_WORKERS ?= $(shell n=$$(nproc 2>/dev/null || echo 1); [ $$n -gt 4 ] && n=4; echo $$n)

.PHONY: install run demo gaze-table gaze-study live-facilitator gaze-sim-report gaze-ceiling gaze-turn-onsets test test-slow test-all bench lint clean video-gaze bench-video import-recordings example-recordings
.PHONY: install-beam video-beam test-scale gpu-check bench-beam-video

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[test]"
	touch $(STAMP)

install: $(STAMP)

## The main job (docs/gaze.md): default corpus → shards → IBC + MSE → the paper's three tables.
run: install
	$(BIN)/python -m experiments.gaze.run --config=experiments/configs/gaze.py:run

## Every facilitator type and fold of the paper's scheme, larger CPU schedule (docs/gaze.md).
## EXTRA_SEEDS=1,2,3: every cell also trains on the 16 simulated sessions of each seed
## (task.extra_corpus_seeds; its report in experiments/results/gaze_table_extra<seeds>).
comma := ,
gaze-table: install
	$(BIN)/python -m experiments.gaze.run --config=experiments/configs/gaze.py:table \
	  $(if $(EXTRA_SEEDS),--config.task.extra_corpus_seeds=$(EXTRA_SEEDS) \
	  --config.task.results_dir=experiments/results/gaze_table_extra$(subst $(comma),_,$(EXTRA_SEEDS)))

## The design study: a design's one-change ablations, both folds, run schedule (docs/gaze_study.md).
## BASE: decisive (the default) or facilitator (the best setpoint design; its record).
BASE ?= decisive
gaze-study: install
	$(BIN)/python -m experiments.gaze.study --config=experiments/configs/gaze.py:run \
	  --config.task.folds=0,1 --base=$(BASE) \
	  --out=experiments/results/$(if $(filter facilitator,$(BASE)),gaze_study,gaze_study_$(BASE)_ablations)

## The live facilitator: selectors trained, run live over whole held-out sessions, exported,
## replayed through the stream interface (docs/live.md).
live-facilitator: install
	$(BIN)/python -m experiments.gaze.live_eval --config=experiments/configs/gaze_live.py:run

## Simulator statistics against the literature (experiments/results/gaze_simulator_stats.md).
gaze-sim-report: install
	$(BIN)/python -m experiments.gaze.sim_report

## The best R² the simulator allows: its own posterior of the facilitator's head on every held-out
## episode, privileged (about 30 min on 2 cores) and, with CAUSAL=1, what a causal policy can know
## (128 episodes per session, about 20 min) (docs/gaze_study.md §D8).
gaze-ceiling: install
	$(BIN)/python -m experiments.gaze.bayes_ceiling $(if $(CAUSAL),--causal --max_episodes=128)

## When the facilitator shifts after a turn starts (seconds, NumPy): the simulated corpus, or with
## CORPUS=<dir> a directory of gaze tables with speech, e.g. imported recordings (§D14).
CORPUS ?=
gaze-turn-onsets: install
	$(BIN)/python -m experiments.gaze.turn_onsets $(if $(CORPUS),--corpus_dir=$(CORPUS))

## The library's classic picture: IBC keeps both branches of y = ±x, MSE averages them.
demo: install
	$(BIN)/python -m experiments.demo_bimodal

## Default (fast) test suite; slow tests are marked and run by `make test-slow`. Each spreads
## its files over TEST_WORKERS processes; TEST_WORKERS=1 runs it in one.
PARALLEL = $(if $(filter-out 0 1,$(TEST_WORKERS)),-n $(TEST_WORKERS) --dist loadfile)
test: install
	$(BIN)/python -m pytest -q $(PARALLEL)

test-slow: install
	$(BIN)/python -m pytest -q -m slow $(PARALLEL)

test-all: install
	$(BIN)/python -m pytest -q -m "slow or not slow" $(PARALLEL)

bench: install
	$(BIN)/python -m experiments.bench_core --out experiments/results/bench_core.json
	$(BIN)/python -m experiments.bench_live --out experiments/results/bench_live.json

## 360° video -> gaze table (docs/video.md). WEIGHTS and SEATS are optional.
VIDEO   ?=
OUT     ?= gaze.csv
WEIGHTS ?=
TYPE    ?=
SEATS   ?=
video-gaze: install
	$(BIN)/python -m data_prep.video.cli --video=$(VIDEO) --weights=$(WEIGHTS) --seats=$(SEATS) --out=$(OUT) \
	  $(if $(TYPE),--facilitator_type=$(TYPE))

## A lab's own recordings -> a checked corpus of gaze tables (docs/own_recordings.md).
## make import-recordings SPEC=examples/recordings/recordings.json OUT=data/gaze/example_corpus
## IMPORT_FLAGS: e.g. --overwrite, --accept_signs, --k=3.
SPEC ?=
IMPORT_FLAGS ?=
import-recordings: install
	@test -n "$(SPEC)" || { echo "error: give SPEC=<spec.json> and OUT=<corpus dir>"; exit 2; }
	@test "$(origin OUT)" != file || { echo "error: give OUT=<corpus dir> (e.g. OUT=data/gaze/my_corpus)"; exit 2; }
	$(BIN)/python -m data_prep.gaze.import_cli --spec=$(SPEC) --out=$(OUT) $(IMPORT_FLAGS)

## The worked example's files (examples/recordings/), regenerated from its script.
example-recordings: install
	$(BIN)/python -m data_prep.gaze.example_recordings --out=examples/recordings

bench-video: install
	$(BIN)/python -m experiments.bench_video

## Running at scale (docs/scale.md). Apache Beam is an optional extra, installed by these targets.
BEAM_STAMP := $(VENV)/.installed-beam-stamp
$(BEAM_STAMP): $(STAMP)
	$(BIN)/python -m pip install -q -e ".[test,beam]"
	touch $(BEAM_STAMP)

install-beam: $(BEAM_STAMP)

## Many 360° videos -> gaze tables on Beam: VIDEOS is a glob (quoted), one table per video in OUT_DIR.
## BEAM_OPTS picks the runner (default: the DirectRunner with one worker process per core).
VIDEOS    ?=
OUT_DIR   ?= data/gaze/video_tables
SEATS_DIR ?=
WORKERS   ?= $(shell nproc)
BEAM_OPTS ?= --direct_running_mode=multi_processing --direct_num_workers=$(WORKERS)
video-beam: install-beam
	$(BIN)/python -m data_prep.video.beam_cli --videos='$(VIDEOS)' --out_dir=$(OUT_DIR) \
	  --weights=$(WEIGHTS) $(if $(SEATS_DIR),--seats_dir=$(SEATS_DIR)) \
	  $(if $(TYPE),--facilitator_type=$(TYPE)) -- $(BEAM_OPTS)

## The Beam, multi-process and accelerator tests (Beam installed first), slow ones included.
test-scale: install-beam
	$(BIN)/python -m pytest -q -m "slow or not slow" tests/data_prep/test_video_beam.py \
	  tests/data_prep/test_video_chunks.py tests/gaze/test_gaze_beam.py tests/test_distributed.py \
	  tests/test_gpu_check.py tests/data_prep/test_l2cs_devices.py

## The hot paths on the default device (a GPU when JAX sees one) against the CPU (a few minutes).
gpu-check: install
	$(BIN)/python -m experiments.gpu_check

## Sequential CLI against Beam workers on synthetic videos (WEIGHTS: an L2CS file of the real size).
bench-beam-video: install-beam
	$(BIN)/python -m experiments.bench_beam_video --weights=$(WEIGHTS)

lint: install
	$(BIN)/ruff check ibc_jax data_prep experiments tests

clean:
	rm -rf $(VENV) build *.egg-info

## N-D particle task (docs/particle.md). LOCK="flock /tmp/ibc-cpu.lock" serialises long jobs on a shared machine.
DIM    ?= 2
LOCK   ?=
PARTICLE_DATA ?= data/tfds
SCHEDULE ?= cpu
IBC    ?= dfo
.PHONY: particle-data particle-ibc particle-mse particle-sweep test-particle

particle-data: install
	test -f $(PARTICLE_DATA)/particle_oracle/dim_$(DIM)/1.0.0/dataset_info.json || \
	  $(BIN)/python -m experiments.particle.policy_eval --dim=$(DIM) --num_episodes=200 \
	    --replicas=10 --dataset_path=$(PARTICLE_DATA)

particle-ibc: particle-data
	$(LOCK) $(BIN)/python -m experiments.particle.train_eval --task=PARTICLE --dim=$(DIM) \
	  --config=experiments/configs/particle_ibc_$(IBC).py:$(SCHEDULE) --tag=dim_$(DIM) \
	  --dataset_path=$(PARTICLE_DATA) --video

particle-mse: particle-data
	$(LOCK) $(BIN)/python -m experiments.particle.train_eval --task=PARTICLE --dim=$(DIM) \
	  --config=experiments/configs/particle_mse.py:$(SCHEDULE) --tag=dim_$(DIM) \
	  --dataset_path=$(PARTICLE_DATA) --video

# SWEEP_STEPS=0: the schedule's own step count (SCHEDULE=original: 100k IBC / 50k MSE).
# The table accumulates: rows of other configs already in it are kept (docs/particle.md).
SWEEP_STEPS ?= 5000
SWEEP_DIMS ?= 1,2,4,8,16,32
SWEEP_AGENTS ?= ibc,mse
particle-sweep: install
	$(LOCK) $(BIN)/python -m experiments.particle.sweep --dims=$(SWEEP_DIMS) \
	  --agents=$(SWEEP_AGENTS) --num_steps=$(SWEEP_STEPS) --eval_episodes=50 \
	  --dataset_path=$(PARTICLE_DATA) --ibc_config=particle_ibc_$(IBC) --schedule=$(SCHEDULE)

test-particle: install
	$(BIN)/python -m pytest -q tests/particle -m "slow or not slow"
