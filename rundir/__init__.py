"""The run folder's contract, below everything that writes or reads one: the folder and
its files (`folder`), the progress line (`progress`), the verdict beyond safe / unsafe
(`verdict`) and the summary's status words and its one reader (`summary`)."""
