name: senavo
sigma_is_variance: false
