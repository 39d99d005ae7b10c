# One command per task; .ci/run calls `make test`, the README's second command.
PYTHON ?= python3
PIP := $(PYTHON) -m pip
PY_DEPS := maturin numpy matplotlib tqdm pytest hypothesis ruff mypy playwright

.PHONY: help deps browser install demo test test-rust test-python lint fmt doc bench clean

help:  ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-12s %s\n", $$1, $$2}'

deps:  ## install the Python packages the build and tests need
	$(PIP) install -q $(PY_DEPS)

browser:  ## Debian's chromium for the browser test (apt-get; Playwright drives /usr/bin/chromium)
	bash .ci/install-browser

install: deps  ## build the extension (release) and install the uupl package
	$(PIP) install -q --no-build-isolation .

demo: install  ## install, then run the main job: `uupl demo` (50 queries, tabletop task)
	$(PYTHON) -m uupl demo

lint:  ## rustfmt, clippy (warnings are errors), rustdoc warnings, ruff
	cargo fmt --all -- --check
	cargo clippy --workspace --all-targets -- -D warnings
	RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps -q
	$(PYTHON) -m ruff check python tests benchmarks
	$(PYTHON) -m mypy

test-rust:  ## Rust unit, integration and doc tests (uupl-core, uupl-sim)
	cargo test

test-python: install browser  ## the Python tests, the package's doctests, and stubtest on the native module
	cd tests && UUPL_REQUIRE_BROWSER=1 $(PYTHON) -m pytest -q -p no:cacheprovider .
	cd /tmp && $(PYTHON) -m pytest -q -p no:cacheprovider --doctest-modules --pyargs uupl
	cd /tmp && $(PYTHON) -m mypy.stubtest uupl._uupl

test: deps lint test-rust test-python  ## everything CI runs: lint, Rust tests, Python tests
	@echo "make test: all checks passed"

fmt:  ## format Rust and Python code
	cargo fmt --all
	$(PYTHON) -m ruff check --fix python tests benchmarks

bench: install  ## criterion benches and the Python benchmark (against BoTorch if installed)
	cargo bench -p uupl-core --bench posterior
	$(PYTHON) benchmarks/bench_python.py

clean:  ## remove build products
	cargo clean
	rm -rf dist *.egg-info
