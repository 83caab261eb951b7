# fg_rfid: `make demo` and `make test` set everything up on a fresh clone, then run.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
DEMO_OUT := out/demo

.PHONY: setup demo test bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[test,train]'
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	mkdir -p $(DEMO_OUT)
	$(BIN)/fg-rfid info data/handheld-exp2a-seed1.mcap
	@echo "== handheld: the factor graph, then the published particle filter, on the same walk"
	$(BIN)/fg-rfid locate data/handheld-exp2a-seed1.mcap
	$(BIN)/fg-rfid locate data/handheld-exp2a-seed1.mcap --method pf
	@echo "== closed loop: the device guides a simulated user to the tag"
	$(BIN)/fg-rfid guide --scenario exp2a --seed 1 --plot $(DEMO_OUT)/guide-exp2a-seed1.png
	@echo "== fixed antennas: a museum visitor (multipath, ETSI hopping, a reference tag)"
	$(BIN)/fg-rfid info data/fixed-human-seed1.mcap
	$(BIN)/fg-rfid track data/fixed-human-seed1.mcap --plot $(DEMO_OUT)/track-fg.png --out $(DEMO_OUT)/track-fg.mcap --json > $(DEMO_OUT)/track-fg.json
	$(BIN)/fg-rfid track data/fixed-human-seed1.mcap --method nn-kf --plot $(DEMO_OUT)/track-nn-kf.png --json > $(DEMO_OUT)/track-nn-kf.json
	@echo "demo: pictures, JSON and the Foxglove file track-fg.mcap (layout docs/foxglove-layout.json) in $(DEMO_OUT)/"

# Tests use a model cache of their own, so nothing trained by hand on this machine hides a
# model that a fresh clone would lack.
test: $(STAMP)
	FG_RFID_CACHE=$(CURDIR)/.cache/test-models MPLBACKEND=Agg $(BIN)/python -m pytest -q -n 2

bench: $(STAMP)
	$(BIN)/fg-rfid bench

clean:
	rm -rf $(VENV) out .pytest_cache
