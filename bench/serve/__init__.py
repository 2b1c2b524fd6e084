"""``bench serve``: a read-only web dashboard over a runs directory (docs/serve.md).

``create_app`` (Flask) serves the runs list and each run's live page; ``bench.cli.serve`` runs it
under waitress. Plots are drawn in the browser by uPlot, vendored in ``static/`` (MIT licence,
``static/uPlot-LICENSE.txt``), so the page needs no network beyond the bench PC.
"""

from bench.serve.app import create_app

__all__ = ["create_app"]
