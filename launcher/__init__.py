"""The `formation` command: scenario files, the launcher, recordings and exports."""
