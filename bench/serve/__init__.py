"""``bench serve``: a read-only web dashboard over a runs directory (docs/serve.md).

``create_app`` (Flask, in ``app.py``) serves the runs list and each run's live page;
``bench.cli.serve`` runs it under waitress. Plots are drawn in the browser by uPlot, vendored in
``static/`` (MIT licence, ``static/uPlot-LICENSE.txt``), so the page needs no network beyond the
bench PC. Flask is imported only when a dashboard is made, not by every ``bench`` command.
"""

from __future__ import annotations


def create_app(*args, **kwargs):
    """The Flask app (``bench.serve.app.create_app``)."""
    # lazy: start-up time (flask is imported only when a dashboard is made, not by every bench command)
    from bench.serve.app import create_app as make

    return make(*args, **kwargs)
