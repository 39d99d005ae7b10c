# One command per task; .ci/run calls `make test`, the README's second command.
#
# Which Python: the active virtual environment if there is one ($VIRTUAL_ENV), otherwise
# the project's own `.venv`, created on first use from $(BASE_PYTHON). Nothing is ever
# installed into a system Python, so a stock Debian/Ubuntu `python3` ("externally
# managed", PEP 668) works as well as pyenv or conda. `make PYTHON=/path/to/python ...`
# uses that interpreter's environment instead.
BASE_PYTHON ?= python3
VENV ?= $(CURDIR)/.venv
ifdef VIRTUAL_ENV
PYTHON ?= $(VIRTUAL_ENV)/bin/python
else
PYTHON ?= $(VENV)/bin/python
endif
PIP := $(PYTHON) -m pip
PY_DEPS := maturin numpy matplotlib scipy pandas tqdm pytest hypothesis ruff mypy playwright starlette uvicorn "psycopg[binary]" psycopg-pool distributed
# the documentation site: MkDocs with Material, and mkdocstrings reading the installed uupl
DOCS_DEPS := mkdocs mkdocs-material "mkdocstrings[python]"
# the packages the Python tests need besides uupl and its web and postgres extras
# (test-wheel installs only these)
TEST_DEPS := pytest hypothesis playwright
# the wheel's fresh environment, and a PATH without cargo or rustc for it
WHEEL_VENV ?= /tmp/uupl-wheel-venv
NO_RUST_PATH := /usr/local/bin:/usr/bin:/bin

.PHONY: help venv deps postgres browser wheel install demo test test-rust test-python test-wheel publish-check lint fmt doc docs bench clean

help:  ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-12s %s\n", $$1, $$2}'

venv:  ## create the project's virtual environment .venv (unless one is active or PYTHON is set)
	@if [ "$(PYTHON)" = "$(VENV)/bin/python" ] && [ ! -x "$(PYTHON)" ]; then \
		echo "creating $(VENV) with $(BASE_PYTHON)"; \
		$(BASE_PYTHON) -m venv $(VENV) || { echo "could not create $(VENV): on Debian/Ubuntu install python3-venv (apt-get install python3-venv), or activate any virtual environment"; exit 1; }; \
	fi

deps: venv  ## install the Python packages the build and tests need (into that environment)
	$(PIP) install -q $(PY_DEPS) $(DOCS_DEPS)

postgres:  ## Debian's PostgreSQL server for the store tests (apt-get; .ci/with-postgres runs a throwaway cluster)
	bash .ci/install-postgres

browser:  ## Debian's chromium for the browser test (apt-get; Playwright drives /usr/bin/chromium)
	bash .ci/install-browser

wheel: deps  ## build the abi3 wheel (release, Python >= 3.10) into dist/
	rm -rf dist
	$(PYTHON) -m maturin build --release --out dist --quiet

install: wheel  ## build the wheel and install it (into the environment above)
	$(PIP) install -q --force-reinstall --no-deps dist/uupl-*.whl

demo: install  ## install, then run the main job: `uupl demo` (50 queries, tabletop task)
	$(PYTHON) -m uupl demo

lint: deps  ## rustfmt, clippy (warnings are errors), rustdoc warnings, ruff
	cargo fmt --all -- --check
	cargo clippy --workspace --all-targets -- -D warnings
	RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps -q
	$(PYTHON) -m ruff check python tests benchmarks
	$(PYTHON) -m mypy

test-rust:  ## Rust unit, integration and doc tests (uupl-core, uupl-sim, and uupl-sim without its robot feature)
	cargo test
	cargo test -q -p uupl-sim --no-default-features --lib

publish-check:  ## `cargo publish --dry-run` of uupl-core and uupl-sim (packages and builds them as crates.io would)
	@# The dry run verifies uupl-sim against the packaged uupl-core as a *registry* crate, and
	@# cargo treats registry crates as immutable: it never re-unpacks one into
	@# $$CARGO_HOME/registry/src/ and never rebuilds one whose artifacts are in target/debug.
	@# A second dry run from the same path would therefore check uupl-sim against the
	@# uupl-core of the first. Drop the unpacked copies and our crates' build artifacts.
	rm -rf "$${CARGO_TARGET_DIR:-target}"/package "$${CARGO_HOME:-$$HOME/.cargo}"/registry/src/*/uupl-core-* "$${CARGO_HOME:-$$HOME/.cargo}"/registry/src/*/uupl-sim-*
	rm -rf "$${CARGO_TARGET_DIR:-target}"/debug/.fingerprint/uupl-core-* "$${CARGO_TARGET_DIR:-target}"/debug/.fingerprint/uupl-sim-* "$${CARGO_TARGET_DIR:-target}"/debug/deps/libuupl_core-* "$${CARGO_TARGET_DIR:-target}"/debug/deps/uupl_core-* "$${CARGO_TARGET_DIR:-target}"/debug/deps/libuupl_sim-* "$${CARGO_TARGET_DIR:-target}"/debug/deps/uupl_sim-*
	cargo publish --dry-run --workspace --exclude uupl-py --allow-dirty

test-python: install browser postgres  ## the Python tests (API tests on SQLite and on a throwaway PostgreSQL), the package's doctests, and stubtest on the native module
	cd tests && UUPL_REQUIRE_BROWSER=1 UUPL_REQUIRE_POSTGRES=1 bash ../.ci/with-postgres $(PYTHON) -m pytest -q -p no:cacheprovider .
	cd /tmp && $(PYTHON) -m pytest -q -p no:cacheprovider --doctest-modules --pyargs uupl
	cd /tmp && $(PYTHON) -m mypy.stubtest uupl._uupl

test-wheel: wheel browser postgres  ## the wheel in a fresh venv, no cargo on the PATH: the Python tests
	rm -rf $(WHEEL_VENV)
	$(PYTHON) -m venv $(WHEEL_VENV)
	env PATH=$(WHEEL_VENV)/bin:$(NO_RUST_PATH) sh -c '! command -v cargo && ! command -v rustc'
	env PATH=$(WHEEL_VENV)/bin:$(NO_RUST_PATH) $(WHEEL_VENV)/bin/python -m pip install -q "$$(ls dist/uupl-*.whl)[web,postgres]" $(TEST_DEPS)
	cd tests && env PATH=$(WHEEL_VENV)/bin:$(NO_RUST_PATH) UUPL_REQUIRE_BROWSER=1 UUPL_REQUIRE_POSTGRES=1 bash ../.ci/with-postgres $(WHEEL_VENV)/bin/python -m pytest -q -p no:cacheprovider .

docs: install  ## the documentation site into site/: mkdocs build --strict (API pages from the installed uupl), rustdoc beside it
	NO_MKDOCS_2_WARNING=1 $(PYTHON) -m mkdocs build --strict --quiet
	RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps -q
	rm -rf site/rustdoc && cp -r "$${CARGO_TARGET_DIR:-target}/doc" site/rustdoc

test: deps lint test-rust publish-check test-python docs test-wheel  ## everything CI runs: lint, Rust tests, Python tests (installed, and from the wheel without Rust), the docs site
	@echo "make test: all checks passed"

fmt: deps  ## format Rust and Python code
	cargo fmt --all
	$(PYTHON) -m ruff check --fix python tests benchmarks

bench: install  ## criterion benches and the Python benchmark (against BoTorch if installed)
	cargo bench -p uupl-core --bench posterior
	$(PYTHON) benchmarks/bench_python.py

clean:  ## remove build products (not .venv)
	cargo clean
	rm -rf dist *.egg-info site
