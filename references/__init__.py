"""PMP-consistent reference data (CasADi + IPOPT): stage problems, solves, identification, certification, HDF5.

Imports ``ocp_snam`` only; never torch. Filled in by issue [3/9].
"""
