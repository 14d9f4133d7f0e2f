# The two commands of the README: `make demo` (the main job) and `make test` (the test suite).
# Both create ./.venv on first use with nothing but Python 3.11 on the machine.

PYTHON ?= python3.11
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
LOCKS  := requirements
UV     ?= $(BIN)/uv
# where pip finds torch 2.13.0+cpu when its own configuration does not (e.g. the PyTorch CPU index)
TORCH_INDEX_URL ?=
PIP_TORCH := $(if $(TORCH_INDEX_URL),--extra-index-url $(TORCH_INDEX_URL))

.PHONY: venv lock demo test lint stack eval eval-v3 eval-v4 eval-v5 eval-v6 eval-v7 eval-v8 eval-v9 eval-v9-grip eval-v10 eval-v11 eval-v12 eval-v13 eval-v14 eval-v15 eval-v16 compose-check clean

# the versions of the lock, hash-checked; then the project itself, without resolving anything
$(STAMP): pyproject.toml $(LOCKS)/dev.txt
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON) on PATH (set PYTHON=...)"; exit 1; }
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q --require-hashes --no-deps $(PIP_TORCH) -r $(LOCKS)/dev.txt
	$(BIN)/python -m pip install -q --no-deps --no-build-isolation -e .
	@touch $(STAMP)

venv: $(STAMP)

## regenerate the locks (Linux x86_64, Python 3.11, torch CPU) from pyproject.toml: dev.txt for
## the venv, then one per image, each a subset of dev.txt (same versions)
UV_COMPILE = $(UV) pip compile -q pyproject.toml $(LOCKS)/build.in --generate-hashes --python-version 3.11 \
	--python-platform x86_64-manylinux_2_28 --custom-compile-command "make lock" \
	--find-links $(TORCH_FIND_LINKS) -c $(LOCKS)/torch-cpu.in
# a page or folder that lists the torch 2.13.0+cpu wheel: pip's own find-links where set
TORCH_FIND_LINKS ?= $(or $(PIP_FIND_LINKS),https://download.pytorch.org/whl/torch/)
lock: $(STAMP)
	$(UV_COMPILE) --extra dev -o $(LOCKS)/dev.txt
	$(UV_COMPILE) -c $(LOCKS)/dev.txt -o $(LOCKS)/gateway.txt
	$(UV_COMPILE) -c $(LOCKS)/dev.txt --extra sim -o $(LOCKS)/sim.txt
	$(UV_COMPILE) -c $(LOCKS)/dev.txt --extra predictor --extra planner -o $(LOCKS)/torch.txt

## the main job: start the stack (local VLM backend, in-process cache without Redis) and run it
demo: $(STAMP)
	$(BIN)/python -m services.demo

## the test suite (unit, contract and end-to-end tests)
test: $(STAMP)
	OMP_WAIT_POLICY=PASSIVE $(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check services tests bench
	$(BIN)/ruff format --check services tests bench
	$(BIN)/mypy services

## all four services as local processes until Ctrl-C
stack: $(STAMP)
	$(BIN)/python -m services.launcher

## the committed evaluation (results/protocol-v2) on TEST seeds only (services/common/seeds.py):
## resumable, finished episodes are skipped; VLMPC takes ~1 s per step here, so the whole
## matrix is many hours of CPU. Each planner's own baseline runs on the same seeds.
EVAL   := $(BIN)/python -m services.eval run --name protocol-v2 --runs-dir results --launch --base-port 17200
ABLATE := vlmpc-rs,vlmpc-pd,vlmpc-vs,vlmpc-oracle
TASKS  := push_button push_off_table put_in_bowl move_to_area wipe_spill long_horizon
eval: $(STAMP)
	$(EVAL) --tasks all --methods traj-vlmpc,traj-straight --inputs all --seeds test:20 --parallel 1
	$(EVAL) --tasks obstructed --methods traj-vlmpc,traj-straight --inputs language --seeds test:20 --parallel 1
	$(EVAL) --tasks new --methods traj-vlmpc,traj-straight --inputs all --seeds test:20 --parallel 1
	$(EVAL) --tasks all --methods vlmpc-prior --inputs all --seeds test:20
	for t in $(TASKS); do $(EVAL) --tasks $$t --methods vlmpc --inputs all --seeds test:20 || exit 1; done
	for t in $(TASKS); do \
	  $(EVAL) --tasks $$t --methods $(ABLATE) --inputs goal --seeds test:10 --gifs 0 || exit 1; \
	done
	$(EVAL) --tasks new --methods vlmpc,vlmpc-prior --inputs language --seeds test:10
	$(BIN)/python -m services.eval report --name protocol-v2 --runs-dir results --readme README.md

## VLMPC and its baseline (test seeds) in a run of their own, then the report against the last
VLMPC_RUN = $(BIN)/python -m services.eval run --runs-dir results --launch --methods vlmpc,vlmpc-prior \
	--seeds test:20 --parallel 1
REPORT    = $(BIN)/python -m services.eval report --runs-dir results

## again on the shipped defaults (Eq. 3 without the history term)
eval-v3: $(STAMP)
	$(VLMPC_RUN) --name protocol-v3 --base-port 17300 --tasks all --inputs all
	$(REPORT) --name protocol-v3 --against protocol-v2

## again with the local rules v12-v13: move_to_area (pushes to an area), long_horizon on
## language input (a place let go beside its object)
eval-v4: $(STAMP)
	$(VLMPC_RUN) --name protocol-v4 --base-port 17400 --tasks move_to_area --inputs all
	$(VLMPC_RUN) --name protocol-v4 --base-port 17400 --tasks long_horizon --inputs language
	$(REPORT) --name protocol-v4 --against protocol-v3

## move_to_area once more with the tracker following the green block by its own colour
eval-v5: $(STAMP)
	$(VLMPC_RUN) --name protocol-v5 --base-port 17400 --tasks move_to_area --inputs all
	$(REPORT) --name protocol-v5 --against protocol-v4

## every task and input again with the local rules v15 (the gripper's position from
## proprioception), language input first
eval-v6: $(STAMP)
	$(VLMPC_RUN) --name protocol-v6 --base-port 17600 --tasks all --inputs language
	$(VLMPC_RUN) --name protocol-v6 --base-port 17600 --tasks all --inputs goal
	$(REPORT) --name protocol-v6 --against protocol-v3

## Eq. 12 in world coordinates (the default since protocol-v7): vlmpc again on both inputs, one
## task after the other so that each finished cell can be kept; vlmpc-prior computes no Eq. 12,
## so its protocol-v6 episodes (same code path, same seeds) are its cells here; the ablations
## on the tasks they had time for (language input)
V7_TASKS := push_off_table move_to_area put_in_bowl wipe_spill push_button long_horizon
V7_RS_TASKS := push_button push_off_table move_to_area put_in_bowl
V7_ORACLE_TASKS := push_button push_off_table
V7_RUN = $(BIN)/python -m services.eval run --runs-dir results --launch --name protocol-v7 \
	--base-port 17800 --seeds test:20 --parallel 2
eval-v7: $(STAMP)
	for i in language goal; do for t in $(V7_TASKS); do \
		$(V7_RUN) --methods vlmpc --inputs $$i --tasks $$t || exit 1; done; done
	for t in $(V7_RS_TASKS); do $(V7_RUN) --methods vlmpc-rs --inputs language --tasks $$t \
		|| exit 1; done
	for t in $(V7_ORACLE_TASKS); do $(V7_RUN) --methods vlmpc-oracle --inputs language \
		--tasks $$t || exit 1; done
	$(REPORT) --name protocol-v7 --against protocol-v6

## local rules v18 (a flat pick aims at half the towel's height; no pixel cost in a wipe): the
## two tasks they change, vlmpc and vlmpc-prior on both inputs; the other cells stay protocol-v7's
V8_RUN = $(BIN)/python -m services.eval run --runs-dir results --launch --name protocol-v8 \
	--base-port 17800 --seeds test:20 --parallel 2 --methods vlmpc,vlmpc-prior
eval-v8: $(STAMP)
	for t in wipe_spill long_horizon; do for i in language goal; do \
		$(V8_RUN) --inputs $$i --tasks $$t || exit 1; done; done
	$(REPORT) --name protocol-v8 --against protocol-v7

## local rules v19 + PLANNER_AIM_HEIGHT_VERBS=["wipe"] (a wipe is swept at 1.2 cm, not on the
## spill's surface): vlmpc on the two tasks with a wipe; φs is unchanged, so vlmpc-prior's
## episodes are protocol-v8's
## (the defaults of the time, pinned: PLANNER_W_GRIP=0, PLANNER_AIM_HEIGHT_VERBS=["wipe"])
V9_RUN = $(BIN)/python -m services.eval run --runs-dir results --launch --name protocol-v9 \
	--base-port 17900 --seeds test:20 --parallel 2 --methods vlmpc
eval-v9: export PLANNER_W_GRIP = 0
eval-v9: export PLANNER_AIM_HEIGHT_VERBS = ["wipe"]
eval-v9: export PLANNER_SURVEY = false
eval-v9: $(STAMP)
	for t in wipe_spill long_horizon; do for i in language goal; do \
		$(V9_RUN) --inputs $$i --tasks $$t || exit 1; done; done
	$(BIN)/python -m services.eval run --runs-dir results --launch --name protocol-v9 \
		--base-port 17900 --seeds test:20 --parallel 2 --methods vlmpc-oracle \
		--inputs language --tasks wipe_spill
	$(BIN)/python -m services.eval run --runs-dir results --launch --name protocol-v9 \
		--base-port 18500 --seeds test:20 --parallel 1 --methods vlmpc-rs \
		--inputs language --tasks put_in_bowl
	$(BIN)/python -m services.eval run --runs-dir results --launch --name protocol-v9 \
		--base-port 18500 --seeds test:20 --parallel 1 --methods vlmpc-rs \
		--inputs goal --tasks put_in_bowl
	$(REPORT) --name protocol-v9 --against protocol-v8

## the opt-in gripper term and the carry's height (PLANNER_W_GRIP, PLANNER_AIM_HEIGHT_VERBS):
## can the cost alone steer vlmpc-rs's random candidates through a pick and a place?
V9G_RUN = $(BIN)/python -m services.eval run --runs-dir results --launch --name protocol-v9-grip \
	--base-port 18000 --seeds test:20 --parallel 2
eval-v9-grip: export PLANNER_W_GRIP = 0.05
eval-v9-grip: export PLANNER_AIM_HEIGHT_VERBS = ["wipe","place"]
eval-v9-grip: export PLANNER_SURVEY = false
eval-v9-grip: $(STAMP)
	$(V9G_RUN) --methods vlmpc-rs,vlmpc --inputs language --tasks put_in_bowl
	$(V9G_RUN) --methods vlmpc-rs --inputs language --tasks wipe_spill
	$(V9G_RUN) --methods vlmpc-rs --inputs goal --tasks put_in_bowl
	$(REPORT) --name protocol-v9-grip --against protocol-v9

## the gripper term and the carry's height on by default (24 Dec 2026): the cells they change —
## long_horizon's place (vlmpc, both inputs; vlmpc-rs), put_in_bowl's vlmpc with goal input and
## vlmpc-oracle; vlmpc-rs with goal input where protocol-v2's 10 seeds were all there was
## (neither setting acts on a reach or a push); the rest of the defaults' put_in_bowl and
## wipe_spill vlmpc-rs cells are protocol-v9-grip's (the same settings)
V10_RUN = $(BIN)/python -m services.eval run --runs-dir results --launch --name protocol-v10 \
	--base-port 20000 --seeds test:20 --parallel 2
eval-v10: export PLANNER_SURVEY = false
eval-v10: $(STAMP)
	for i in language goal; do $(V10_RUN) --methods vlmpc --inputs $$i --tasks long_horizon \
		|| exit 1; done
	$(V10_RUN) --methods vlmpc-rs --inputs language --tasks long_horizon
	$(V10_RUN) --methods vlmpc --inputs goal --tasks put_in_bowl
	$(V10_RUN) --methods vlmpc-oracle --inputs language --tasks put_in_bowl
	for t in push_button push_off_table move_to_area long_horizon; do \
		$(V10_RUN) --methods vlmpc-rs --inputs goal --tasks $$t || exit 1; done
	$(V10_RUN) --methods vlmpc-oracle --inputs language --tasks long_horizon
	$(V10_RUN) --methods vlmpc-rs --inputs goal --tasks wipe_spill
	$(REPORT) --name protocol-v10 --against protocol-v9

## the survey of O_0 on by default (24 Dec 2026): the vlmpc and vlmpc-oracle cells with steps
## where φC's sub-goal was missing (long_horizon, move_to_area; both cores: two stacks)
V11_RUN = $(BIN)/python -m services.eval run --runs-dir results --launch --name protocol-v11 \
	--seeds test:20 --parallel 1
eval-v11: export PLANNER_SURVEY = true
eval-v11: $(STAMP)
	( for i in language goal; do for t in long_horizon move_to_area; do \
		$(V11_RUN) --base-port 23000 --methods vlmpc --inputs $$i --tasks $$t || exit 1; \
	done; done ) & a=$$!; \
	for t in long_horizon move_to_area; do \
		$(V11_RUN) --base-port 24000 --methods vlmpc-oracle --inputs language --tasks $$t \
		|| exit 1; done; wait $$a
	for t in long_horizon put_in_bowl wipe_spill move_to_area; do \
		$(V11_RUN) --base-port 24000 --methods vlmpc-rs --inputs language --tasks $$t || exit 1; done
	@# the kept cells' episodes with a step that had no VLM cost (results/protocol-v11/NOTE.md),
	@# and one episode each without such a step, which must replay step for step
	$(V11_RUN) --base-port 25000 --methods vlmpc-oracle --inputs language --tasks wipe_spill \
		--seeds 20000,20001
	$(V11_RUN) --base-port 25000 --methods vlmpc-rs --inputs goal --tasks move_to_area \
		--seeds 20000,20001,20004,20006,20008,20009,20012,20015,20017
	$(V11_RUN) --base-port 25000 --methods vlmpc-rs --inputs goal --tasks put_in_bowl \
		--seeds 20000,20002,20004-20008,20010,20013-20018
	$(V11_RUN) --base-port 25000 --methods vlmpc-rs --inputs goal --tasks wipe_spill \
		--seeds 20000-20014,20016,20018,20019
	$(V11_RUN) --base-port 25000 --methods vlmpc-rs --inputs goal --tasks long_horizon \
		--seeds 20000-20005,20007-20019
	$(REPORT) --name protocol-v11 --against protocol-v10

## the sweep term, opt-in (PLANNER_W_SWEEP, 24 Dec 2026): wipe_spill's vlmpc and vlmpc-oracle
## and long_horizon's vlmpc, language input (results/protocol-v12-sweep; both cores: two stacks)
V12_RUN = $(BIN)/python -m services.eval run --runs-dir results --launch --name protocol-v12-sweep \
	--seeds test:20 --parallel 1 --inputs language
eval-v12: export PLANNER_W_SWEEP = 1
eval-v12: export PLANNER_MESS_FIXED = true
eval-v12: $(STAMP)
	( $(V12_RUN) --base-port 26000 --methods vlmpc --tasks wipe_spill && \
	  $(V12_RUN) --base-port 26000 --methods vlmpc --tasks long_horizon ) & a=$$!; \
	$(V12_RUN) --base-port 27000 --methods vlmpc-oracle --tasks wipe_spill && wait $$a
	$(REPORT) --name protocol-v12-sweep --against protocol-v9

## recalled sub-goals, opt-in (PLANNER_RECALL, rules v20, 24 Dec 2026): long_horizon's vlmpc on
## both inputs and vlmpc-oracle on language (results/protocol-v13-recall; both cores: two stacks)
V13_RUN = $(BIN)/python -m services.eval run --runs-dir results --launch --name protocol-v13-recall \
	--seeds test:20 --parallel 1 --methods vlmpc --tasks long_horizon
eval-v13: export PLANNER_RECALL = true
eval-v13: $(STAMP)
	$(V13_RUN) --base-port 28000 --inputs language & a=$$!; \
	$(V13_RUN) --base-port 29000 --inputs goal && wait $$a
	$(V13_RUN) --base-port 28000 --inputs language --methods vlmpc-oracle --seeds 20000-20009 & a=$$!; \
	$(V13_RUN) --base-port 29000 --inputs language --methods vlmpc-oracle --seeds 20010-20019 && wait $$a
	$(REPORT) --name protocol-v13-recall --against protocol-v11

## the sampling mean's height step to φC's aim in a wipe, opt-in (PLANNER_MEAN_HEIGHT_VERBS, 24 Dec
## 2026): wipe_spill's vlmpc, vlmpc-prior (both inputs) and vlmpc-oracle (language), long_horizon's
## vlmpc-prior (both inputs) in results/protocol-v14-hold; long_horizon's vlmpc (both inputs) with
## PLANNER_RECALL as well in results/protocol-v14-hold-recall (both cores: two stacks)
V14_RUN = $(BIN)/python -m services.eval run --runs-dir results --launch --seeds test:20 --parallel 1
eval-v14: export PLANNER_MEAN_HEIGHT_VERBS = ["wipe"]
eval-v14: $(STAMP)
	( $(V14_RUN) --name protocol-v14-hold --base-port 30000 --methods vlmpc-oracle \
	    --tasks wipe_spill --inputs language --seeds 20000-20009 && \
	  PLANNER_RECALL=true $(V14_RUN) --name protocol-v14-hold-recall --base-port 30000 \
	    --methods vlmpc --tasks long_horizon --inputs language,goal ) & a=$$!; \
	( $(V14_RUN) --name protocol-v14-hold --base-port 31000 --methods vlmpc-oracle \
	    --tasks wipe_spill --inputs language --seeds 20010-20019 && \
	  $(V14_RUN) --name protocol-v14-hold --base-port 31000 --methods vlmpc,vlmpc-prior \
	    --tasks wipe_spill --inputs language,goal && \
	  $(V14_RUN) --name protocol-v14-hold --base-port 31000 --methods vlmpc-prior \
	    --tasks long_horizon --inputs language,goal ) && wait $$a
	$(REPORT) --name protocol-v14-hold --against protocol-v8
	$(REPORT) --name protocol-v14-hold-recall --against protocol-v13-recall

## the mean's height in a wipe on by default (PLANNER_MEAN_HEIGHT_VERBS=["wipe"], 24 Dec 2026): the
## cells protocol-v14 did not run, long_horizon's vlmpc (both inputs) and vlmpc-oracle (language),
## in results/protocol-v15 (both cores: two stacks)
V15_RUN = $(BIN)/python -m services.eval run --runs-dir results --launch --name protocol-v15 \
	--seeds test:20 --parallel 1 --tasks long_horizon
eval-v15: $(STAMP)
	( $(V15_RUN) --base-port 32000 --methods vlmpc-oracle --inputs language --seeds 20000-20009 && \
	  $(V15_RUN) --base-port 32000 --methods vlmpc --inputs language ) & a=$$!; \
	( $(V15_RUN) --base-port 33000 --methods vlmpc-oracle --inputs language --seeds 20010-20019 && \
	  $(V15_RUN) --base-port 33000 --methods vlmpc --inputs goal ) && wait $$a
	$(REPORT) --name protocol-v15 --against protocol-v11

# the mean's height held over the horizon (hold_height_path): the cells whose candidates it
# changes (vlmpc-prior executes the same first steps)
V16_RUN = $(BIN)/python -m services.eval run --runs-dir results --launch --name protocol-v16 \
	--seeds test:20 --parallel 1
eval-v16: $(STAMP)
	( $(V16_RUN) --base-port 32000 --tasks wipe_spill --methods vlmpc-oracle --inputs language --seeds 20000-20009 && \
	  $(V16_RUN) --base-port 32000 --tasks wipe_spill --methods vlmpc --inputs language && \
	  $(V16_RUN) --base-port 32000 --tasks long_horizon --methods vlmpc --inputs language ) & a=$$!; \
	( $(V16_RUN) --base-port 33000 --tasks wipe_spill --methods vlmpc-oracle --inputs language --seeds 20010-20019 && \
	  $(V16_RUN) --base-port 33000 --tasks wipe_spill --methods vlmpc --inputs goal && \
	  $(V16_RUN) --base-port 33000 --tasks long_horizon --methods vlmpc --inputs goal ) && wait $$a
	$(REPORT) --name protocol-v16 --against protocol-v14-hold,protocol-v15

compose-check:
	docker-compose -f docker-compose.yml config -q

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
