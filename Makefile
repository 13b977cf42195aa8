# Two commands for a newcomer: `make demo` and `make test`. Every target creates .venv if missing.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO := demo

.PHONY: install demo test test-slow bench bench-paper bench-research bench-robosuite lint datasets clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# The CPU build of torch first: a plain `torch` requirement would pull a multi-GB CUDA build.
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# The whole pipeline on the embedded maze, a few minutes on 2 cores; figures land in demo/.
demo: $(STAMP)
	rm -rf $(DEMO) && mkdir -p $(DEMO)
	$(BIN)/tdrp collect 'maze:medium?start=random' --policy expert --episodes 200 --num-envs 2 --seed 0 -o $(DEMO)/expert
	$(BIN)/tdrp collect 'maze:medium?start=random' --policy expert --episodes 50 --seed 1000 -o $(DEMO)/held-out.mcap
	$(BIN)/tdrp info $(DEMO)/expert
	$(BIN)/tdrp fit-encoder $(DEMO)/expert --step 25 -o $(DEMO)/encoder.pt
	$(BIN)/tdrp eval-encoder $(DEMO)/encoder.pt $(DEMO)/held-out.mcap --env maze:medium
	$(BIN)/tdrp viz --landscape $(DEMO)/encoder.pt $(DEMO)/held-out.mcap --env maze:medium -o $(DEMO)/landscape.png
	$(BIN)/tdrp goals $(DEMO)/encoder.pt $(DEMO)/expert -o $(DEMO)/goals.pt
	$(BIN)/tdrp shape $(DEMO)/encoder.pt $(DEMO)/goals.pt -o $(DEMO)/reward.pt
	$(BIN)/tdrp shape --explain $(DEMO)/reward.pt $(DEMO)/held-out.mcap
	$(BIN)/tdrp train maze:medium --timesteps 100000 -o $(DEMO)/raw-ppo
	$(BIN)/tdrp train maze:medium --timesteps 100000 --reward-model $(DEMO)/reward.pt -o $(DEMO)/tdrp-ppo
	$(BIN)/tdrp evaluate maze:medium $(DEMO)/raw-ppo/policy.zip --episodes 20
	$(BIN)/tdrp evaluate maze:medium $(DEMO)/tdrp-ppo/policy.zip --episodes 20
	$(BIN)/tdrp curves $(DEMO)/raw-ppo $(DEMO)/tdrp-ppo --title 'maze:medium, sparse reward' -o $(DEMO)/success.png

test: $(STAMP)
	$(BIN)/python -m pytest -m "not slow" -q -n 2 --dist loadfile

test-slow: $(STAMP)
	$(BIN)/python -m pytest -m slow -q

bench: $(STAMP)
	$(BIN)/python -m bench.bench_data
	$(BIN)/python -m bench.bench_encoder
	$(BIN)/python -m bench.bench_robosuite_speed
	$(BIN)/python -m bench.bench_reward

# The paper's comparisons, rerunnable: every encoder's distance quality (with the step ablation),
# PPO over 3 seeds for raw reward and each reward model on maze:medium and maze:detour, each with
# and without 16 distractor dims, and skill chaining through a waypoint; writes bench/RESULTS.md and
# its PNGs, and the figures behind them in bench/results/paper/ (committed: a fresh machine rewrites
# the same report). Many hours on 2 cores (`--mazes medium` for one maze); runs are cached in
# ~/.cache/tdrp/bench/paper ($TDRP_BENCH_CACHE/paper if that is set), so an interrupted run resumes.
bench-paper: $(STAMP)
	$(BIN)/python -m bench.bench_paper

# Long: distance quality of every method on four mazes (about 40 min) and the PPO shaping
# comparisons on maze:medium, maze:detour and the detour with 16 distractors (about an hour each
# on 2 cores); SAC on the detour (raw, qrl, the true distance; 100k env steps, a third of PPO's:
# SAC makes one gradient step per env step, about 50 env steps/s, so 9 runs take 5 hours or so);
# the PPO settings behind the maze preset (about an hour), and distance and shaping over ten
# generated layouts (bench/LAYOUTS.md; hours).
bench-research: $(STAMP)
	$(BIN)/python -m bench.bench_distance
	$(BIN)/python -m bench.bench_shaping --maze medium
	$(BIN)/python -m bench.bench_shaping --maze detour --arms raw,tdrp,qrl,qrl-mixed,true --skip-overhead
	$(BIN)/python -m bench.bench_shaping --maze detour --distractors 16 --arms raw,tdrp,qrl,qrl-online,true --skip-overhead
	$(BIN)/python -m bench.bench_shaping --maze detour --arms sac-raw,sac-qrl,sac-true --steps 100000 --skip-overhead
	$(BIN)/python -m bench.bench_presets
	$(BIN)/python -m bench.bench_layouts

# robosuite, the paper's own domain: SAC and PPO with the sparse reward, the reward model and
# robosuite's dense reward on Door (3 seeds) and Lift, then the other three tasks; writes
# bench/ROBOSUITE.md. Many hours on 2 cores: every run is cached and resumes (TDRP_BENCH_CACHE
# moves the cache out of the work tree).
bench-robosuite: $(STAMP)
	$(BIN)/python -m bench.bench_robosuite

# ruff, and the import contract (pyproject.toml, [tool.importlinter]): data flows one way.
lint: $(STAMP)
	$(BIN)/ruff check tdrp_cli tests bench
	$(BIN)/lint-imports

datasets: $(STAMP)
	$(BIN)/tdrp collect 'maze:medium?start=random' --policy expert --episodes 200 --seed 0 -o datasets/maze-medium-expert.mcap --force
	$(BIN)/tdrp collect 'maze:detour?start=random' --policy expert --episodes 200 --seed 0 -o datasets/maze-detour-expert.mcap --force

clean:
	rm -rf $(VENV) $(DEMO)
