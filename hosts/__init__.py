"""Where a run's processes start: the fork server that starts them on this machine
(`forkserver`), the `formation host` daemon that starts agents on another one (`daemon`),
and the launcher's side of placing agents on such hosts (`placement`)."""
