"""The `formation` command (`main`): each subcommand parses its arguments here and calls
the room that does the work; `running` is status and stop of a running run, `inject` is
`formation fault`, `lawcheck` is `formation laws`. Nothing imports this package."""
