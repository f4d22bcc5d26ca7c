"""Analysis of recordings (SPEC §7): metrics, plots and the `tsic-analyze` command."""
