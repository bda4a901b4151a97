# Population-based training by truncation selection (Jaderberg et al. 2017; lwh/train/pbt.py):
# every 1e6 env steps, at that evaluation, the bottom quarter of the population by
# eval/success_rate copies a member of the top quarter (weights, optimizer state, sigma_h,
# beta, lr and entropy_coef) and multiplies sigma_h and beta each by 0.8 or 1.25 (pbt.perturb
# may name lr and entropy_coef too; the schema's defaults,
# lwh/schema.py, PbtSchema: quantile, metric, perturb, factors, seed).
interval: 1000000
