"""What a run acts in and with, below the algorithms (which import it) and above the
simulator and the priors (which it imports): a run's context (``context``: task, prior,
seed), episodes of a batched policy (``rollout``) and demonstrations from the priors
(``demos``)."""
