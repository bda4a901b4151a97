"""Learning algorithms: LwH and A3C (one module, ``lwh.algos.lwh``) and their runners."""
