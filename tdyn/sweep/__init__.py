"""Design-space sweeps (docs/model.md section 1, section 7): the Cartesian product of grids over vehicle and scenario
fields, evaluated in fixed-size chunks by vmap, sharded over the devices, with optional sensitivities.

- grid.py: the axes (vehicle fields, static choices such as `driveline.axle_diff=nospin,locked`, one
  compile per combination, and scenario fields `steer.mode`, `steer.radius_m`, `scenario.*`), their
  product and the checks that the grid fits the vehicle and the kind of sweep;
- point.py: the point function (steady state, or a rollout on a tdyn.backend stepper) and its Plan;
- layout.py: where each point lives (its group of static choices, its part of `chunk` rows), computed
  on demand, so nothing is built over the whole grid;
- devices.py: the parts dealt over the devices (of every process under jax.distributed), one
  single-device program each, so the table does not depend on the device or process count;
- evaluate.py: `prepare` (check and plan), `evaluate` (parts -> Result in memory), `stream` (parts ->
  Parquet parts in a folder -> table files, flat memory, resumable; docs/model.md section 7.1) and `run`;
- store.py: the streamed sweep's parts and manifest, and the table assembled from them;
- table.py: the Result, its CSV / Parquet files, the totals, the sensitivity ranking, the summary and figures.

    axes = [sweep.parse_grid("body.cog_x_m=1.0:2.0:21"), sweep.axis("steer.mode", ["fws", "4ws"]),
            sweep.axis("steer.radius_m", [4.7, 6.6, 8.8])]
    result = sweep.run(params, axes, steady=True, grad=True)
    sweep.write("out/turns", result)
    # or, for grids larger than the memory (and over the processes of a jax.distributed job):
    result, totals = sweep.stream(sweep.prepare(params, axes, steady=True), "out/big")   # table.csv, table.parquet
"""

from tdyn.sweep.devices import LANES as LANES
from tdyn.sweep.evaluate import DEFAULT_CHUNK as DEFAULT_CHUNK
from tdyn.sweep.evaluate import Sweep as Sweep
from tdyn.sweep.evaluate import evaluate as evaluate
from tdyn.sweep.evaluate import prepare as prepare
from tdyn.sweep.evaluate import run as run
from tdyn.sweep.evaluate import stream as stream
from tdyn.sweep.grid import MODE as MODE
from tdyn.sweep.grid import SCENARIO as SCENARIO
from tdyn.sweep.grid import SWEEP_PROTOCOLS as SWEEP_PROTOCOLS
from tdyn.sweep.grid import Axis as Axis
from tdyn.sweep.grid import axis as axis
from tdyn.sweep.grid import check_corners as check_corners
from tdyn.sweep.grid import parse_grid as parse_grid
from tdyn.sweep.grid import points as points
from tdyn.sweep.layout import Layout as Layout
from tdyn.sweep.point import DEFAULT_OUTPUTS as DEFAULT_OUTPUTS
from tdyn.sweep.point import STRAIGHT_OUTPUTS as STRAIGHT_OUTPUTS
from tdyn.sweep.point import Plan as Plan
from tdyn.sweep.point import command as command
from tdyn.sweep.point import output_names as output_names
from tdyn.sweep.point import template as template
from tdyn.sweep.table import PLOTTED as PLOTTED
from tdyn.sweep.table import Result as Result
from tdyn.sweep.table import Totals as Totals
from tdyn.sweep.table import failed_points as failed_points
from tdyn.sweep.table import figure as figure
from tdyn.sweep.table import grad_column as grad_column
from tdyn.sweep.table import read_table as read_table
from tdyn.sweep.table import sensitivity_ranking as sensitivity_ranking
from tdyn.sweep.table import summary as summary
from tdyn.sweep.table import table_csv as table_csv
from tdyn.sweep.table import table_parquet as table_parquet
from tdyn.sweep.table import write as write
from tdyn.sweep.table import write_figures as write_figures
