"""Design-space sweeps (docs/model.md section 1, section 7): the Cartesian product of grids over vehicle and scenario
fields, evaluated in fixed-size chunks by vmap, sharded over the devices, with optional sensitivities.

- grid.py: the axes (vehicle fields, static choices such as `driveline.axle_diff=nospin,locked`, one
  compile per combination, and scenario fields `steer.mode`, `steer.radius_m`, `scenario.*`), their
  product and the checks that the grid fits the vehicle and the kind of sweep;
- point.py: the point function (steady state, or a rollout on a tdyn.backend stepper) and its Plan;
- devices.py: chunks sharded over the devices, one single-device program each, so the table does not
  depend on the device count;
- evaluate.py: `prepare` (check and plan), `evaluate` (chunks -> Result) and `run` (both);
- table.py: the Result, its CSV / Parquet files, the sensitivity ranking, the summary and figures.

    axes = [sweep.parse_grid("body.cog_x_m=1.0:2.0:21"), sweep.axis("steer.mode", ["fws", "4ws"]),
            sweep.axis("steer.radius_m", [4.7, 6.6, 8.8])]
    result = sweep.run(params, axes, steady=True, grad=True)
    sweep.write("out/turns", result)
"""

from tdyn.sweep.devices import LANES as LANES
from tdyn.sweep.evaluate import DEFAULT_CHUNK as DEFAULT_CHUNK
from tdyn.sweep.evaluate import Sweep as Sweep
from tdyn.sweep.evaluate import evaluate as evaluate
from tdyn.sweep.evaluate import prepare as prepare
from tdyn.sweep.evaluate import run as run
from tdyn.sweep.grid import MODE as MODE
from tdyn.sweep.grid import SCENARIO as SCENARIO
from tdyn.sweep.grid import SWEEP_PROTOCOLS as SWEEP_PROTOCOLS
from tdyn.sweep.grid import Axis as Axis
from tdyn.sweep.grid import axis as axis
from tdyn.sweep.grid import check_corners as check_corners
from tdyn.sweep.grid import parse_grid as parse_grid
from tdyn.sweep.grid import points as points
from tdyn.sweep.point import DEFAULT_OUTPUTS as DEFAULT_OUTPUTS
from tdyn.sweep.point import STRAIGHT_OUTPUTS as STRAIGHT_OUTPUTS
from tdyn.sweep.point import Plan as Plan
from tdyn.sweep.point import command as command
from tdyn.sweep.point import output_names as output_names
from tdyn.sweep.point import template as template
from tdyn.sweep.table import PLOTTED as PLOTTED
from tdyn.sweep.table import Result as Result
from tdyn.sweep.table import failed_points as failed_points
from tdyn.sweep.table import figure as figure
from tdyn.sweep.table import grad_column as grad_column
from tdyn.sweep.table import sensitivity_ranking as sensitivity_ranking
from tdyn.sweep.table import summary as summary
from tdyn.sweep.table import table_csv as table_csv
from tdyn.sweep.table import table_parquet as table_parquet
from tdyn.sweep.table import write as write
from tdyn.sweep.table import write_figures as write_figures
