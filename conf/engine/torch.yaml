# The same simulator and learner on torch tensors (lwh/engine); engine.device=cpu (the
# schema's default), cuda or cuda:N.
name: torch
