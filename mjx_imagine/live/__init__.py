"""The live view: the run drawn in a browser while it plans (plan --live), or afterwards from its
run.json (python -m mjx_imagine.view). scene.py: what is drawn, as data; server.py: the page and
its websocket; watcher.py: the planner's watch (planning/watch.py) that feeds them; page.html: the
page. Needs the `live` extra (websockets); nothing here is imported unless asked for."""

# The modules other packages and the benchmarks may import (tests/test_api.py checks that they
# import no others); naming them here imports nothing.
__all__ = ["watcher"]
