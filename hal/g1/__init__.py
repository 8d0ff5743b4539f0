"""The Unitree G1 backend over DDS (`rt/lowstate`, `rt/lowcmd`), and the DDS transport it shares
with the sim bridge (`shs_runtime.bridge`).

Only this package imports DDS. `hal.g1.config` and `hal.g1.remote` do not, so the CLI can read
the configuration without loading the DDS library.
"""
