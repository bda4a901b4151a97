"""lwh: deep RL for UAV navigation with sparse rewards and non-expert helpers."""
