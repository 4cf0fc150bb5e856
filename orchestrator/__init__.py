"""maglev-cosim orchestrator: master algorithms over the FMUs, reference solve, CLI."""
