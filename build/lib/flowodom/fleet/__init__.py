"""Fleet scale on Dask: many logs and variants in one command (`batch`), Monte Carlo
consistency studies of the simulator (`study`) and noise densities fitted from logs with a
reference (`tune`). The CLI commands of the same names call these modules; docs/scale-out.md
shows how to run them on a cluster."""
