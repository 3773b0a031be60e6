"""Many runs: sweeps over a grid, their tables and plots, on a cluster; generated scenarios."""
