backend: none
tracking_uri: null
experiment: lwh
flush_every_s: 30.0
