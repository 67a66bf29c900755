"""``donkey-l2d bench compare``: the real car, and one or more simulator results folders (one
per camera look), side by side. The question it answers: which sim look reproduces the real
car's numbers and the paper's orderings better? A folder that is only partly run shows what it
has: "-" for a missing cell, "not run" for a missing task, "not yet" for an ordering whose cells
are not all finished.

One module per job: ``sources`` (reading the results folders), ``task1_cells`` (Task 1 beside
the real car), ``shape`` (the shape of learning, stuck runs), ``orderings`` (the paper's
orderings as checks), ``task2_task3`` (Task 2 and 3 rows), ``render`` (the Markdown page),
``figure`` (the curves figure), ``page`` (all of it put together and written); ``common``
holds what every table shares.
"""

from .common import AGENTS, DRIVERS, REAL
from .figure import curves_figure
from .orderings import CHECKS, checks, real_view
from .page import compare, write_compare
from .render import render_compare
from .shape import GRADUAL_EPISODES, GROWN_STEPS, episode_lengths, shape_rows, stuck_rows
from .sources import parse_looks
from .task1_cells import METRICS, task1_rows
from .task2_task3 import task2_rows, task3_rows

__all__ = [
    "AGENTS", "CHECKS", "DRIVERS", "GRADUAL_EPISODES", "GROWN_STEPS", "METRICS", "REAL",
    "checks", "compare", "curves_figure", "episode_lengths", "parse_looks", "real_view",
    "render_compare", "shape_rows", "stuck_rows", "task1_rows", "task2_rows", "task3_rows",
    "write_compare",
]
