"""maglev-cosim physics core: plain Python (numpy, scipy, python-control), no FMI."""
