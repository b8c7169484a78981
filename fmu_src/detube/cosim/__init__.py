"""Co-simulation: the FMU through FMPy, ngspice circuits through PySpice, mechanical loads, and the master."""
