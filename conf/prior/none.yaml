# No prior: only valid with algo=a3c.
name: none
