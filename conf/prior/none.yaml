# No prior: only valid with algo=a3c.
name: none
sigma_is_variance: false
