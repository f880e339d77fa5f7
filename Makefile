# refpose — entry points. Every target first runs the idempotent set-up (scripts/setup.sh).
VENV   ?= .venv
CORES  ?= 2
BIN    := $(VENV)/bin
export PYOPENGL_PLATFORM ?= egl
export PATH := $(abspath $(BIN)):$(PATH)

.PHONY: setup demo test test-slurm lint bench bench-scale dry-run clean help

help:
	@echo "make setup    install system libraries (root), the pinned .venv and refpose"
	@echo "make demo     setup, then snakemake --cores $(CORES) on the default dataset (synthtown); after a crash or kill it unlocks and resumes"
	@echo "make test     setup, then make lint, then the test suite (pytest)"
	@echo "make test-slurm  setup, then only the SLURM test (tests/test_slurm.py: a one-node cluster on localhost; root)"
	@echo "make lint     setup, then ruff (check, format), snakefmt and snakemake --lint (all must be clean)"
	@echo "make bench    setup, then the refinement benchmark (needs the default dataset's mesh: make demo) and the scoring benchmark"
	@echo "make bench-scale  setup, then the scaling benchmark: the mesh replicated 1x, 4x, 16x, refinement with and without tiles and levels of detail (needs the default dataset's mesh; up to ~2 GB, ~15 min; docs/scaling.md)"
	@echo "make dry-run  setup, then snakemake -n (what would run, and why)"
	@echo "make clean    remove results/, logs/, benchmarks/ and generated synthetic datasets"

setup:
	@VENV=$(VENV) bash scripts/setup.sh

demo: setup
	@$(BIN)/python -m refpose.smk unlock-stale --snakemake $(BIN)/snakemake
	@echo "[demo] snakemake --cores $(CORES) --rerun-incomplete"
	@$(BIN)/snakemake --cores $(CORES) --rerun-incomplete || { echo "[demo] FAILED: snakemake stopped; the failing rule's log is named above (logs/...)" >&2; exit 1; }

lint: setup
	@echo "[lint] ruff check, ruff format --check, snakefmt --check, snakemake --lint"
	@$(BIN)/ruff check . && $(BIN)/ruff format --check . && $(BIN)/snakefmt --check Snakefile rules/ \
		&& $(BIN)/snakemake --lint --cores 1 >logs/lint.log 2>&1 && ! grep -qE "^Lints for|warning" logs/lint.log \
		|| { echo "[lint] FAILED (logs/lint.log for snakemake --lint); 'ruff format . && snakefmt Snakefile rules/' fixes the format" >&2; exit 1; }

test: lint
	@echo "[test] pytest"
	@$(BIN)/python -m pytest -q -rs --durations=15 tests || { echo "[test] FAILED: see the failures above" >&2; exit 1; }

test-slurm: setup
	@$(BIN)/python -m pytest -q -rs tests/test_slurm.py || { echo "[test-slurm] FAILED: see the failures above" >&2; exit 1; }

bench: setup
	@$(BIN)/python -m refpose.bench --dataset synthtown --threads $(CORES)
	@$(BIN)/python -m refpose.evaluate.bench --out benchmarks/evaluate_bench.json

bench-scale: setup
	@$(BIN)/python -m refpose.bench_scale --dataset synthtown --far-m 120 --lod-px 2 4 --out benchmarks/scale_bench.json
	@$(BIN)/python -m refpose.bench_scale --dataset synthtown --scales 1 16 --gap-m 400 --out benchmarks/scale_bench_gap.json
	@$(BIN)/python -m refpose.bench_scale --dataset synthtown --scales 1 16 --queries 6 --far-m 60 --rounds 2 --only 'whole mesh' 'tiles, occlusion' 'tiles, occlusion, far 60 m' --out benchmarks/scale_bench_rounds.json

dry-run: setup
	@$(BIN)/snakemake -n --cores $(CORES)

clean:
	rm -rf results logs benchmarks data/synthtown data/synthtown_tiny .snakemake
