"""Co-simulation: the Satellite + Detumbler loop on fmpy (cosim), as an SSP package (ssp), and on
libcosim (libcosim_run)."""
