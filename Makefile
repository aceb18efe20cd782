# The two README commands are `make run` and `make test`; each bootstraps .venv on first use.
.PHONY: run test bench experiment venv
ARGS ?=

venv:
	scripts/bootstrap

run:
	scripts/run $(ARGS)

test:
	scripts/test $(ARGS)

bench: venv
	. scripts/ros-env && .venv/bin/python bench/closed_loop_speed.py $(ARGS)

experiment: venv
	.venv/bin/python -m ewh_control.experiment.grid $(ARGS)
