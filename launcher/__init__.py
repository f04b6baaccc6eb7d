"""The run supervisor: `formation run` hosts the router, starts the world and the agents,
watches them, stops them and writes the summary (`run`); the live view (`live`); the
launcher's side of kill faults (`actions`)."""
