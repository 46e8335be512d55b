# Two commands from a fresh clone (each creates .venv when absent):
#   make demo   - set up, then run the main job on the bundled default
#   make test   - set up, then run the test suite
PY := .venv/bin/python
export YOLO_OFFLINE := 1
export MPLBACKEND := Agg

.PHONY: demo test venv bench-data clean

venv:
	@bash tools/setup_env.sh

# exit status 1 means the run completed and some success criterion failed (the verdict and the reasons
# are printed and in out/demo/summary.json); anything else is an error
demo: venv
	@$(PY) -m tbbf_planner solve problems/paper_stamping_com_relayout.yaml -o out/demo --html; rc=$$?; \
	  if [ $$rc -eq 1 ]; then echo "(demo completed: see out/demo/summary.json for the failed criteria)"; \
	  elif [ $$rc -ne 0 ]; then exit $$rc; fi

test: venv
	$(PY) -m pytest -q

# The paper's dataset shape: 52 demonstrations of each of the 6 training tasks (312), plus one-shot
# demonstrations of the 5 novel tasks.
bench-data: venv
	$(PY) -m tbbf_planner data generate --task training --scenario sim --n 52 --seed 0 --payload-mass-range 0.02 1.5 --out data/train
	$(PY) -m tbbf_planner data generate --task novel --scenario com --n 1 --seed 0 --out data/novel

clean:
	rm -rf out .pytest_cache
