# torch on the first GPU where one is present, numpy on the CPU otherwise.
name: auto
device: auto
