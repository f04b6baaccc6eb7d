"""Who may do what in a run, beside the bus: the swarm's certificate authority (`authority`,
`formation keys`), a run's credentials and access rules (`runaccess`) and the router's
session guard (`guard`). docs/security.md is the threat model."""
