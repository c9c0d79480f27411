PYTHON ?= python3

.PHONY: install demo test test-all clean

install:
	$(PYTHON) -m pip install -e ".[test]"

# install, then embed the built-in Swiss roll with the shipped demo config
demo: install
	sake run configs/demo_swiss_roll.yaml

test:
	$(PYTHON) -m pytest -q

# include the slow, marked tests
test-all:
	$(PYTHON) -m pytest -q -m "slow or not slow"

clean:
	rm -rf runs
