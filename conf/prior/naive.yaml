name: naive
sigma_is_variance: false
first_leg: north_south    # east_west: the released code's order
reset_each_episode: true  # false: the released code keeps the tolerances across episodes
map_size_m: null          # 3000: the released code's map size for de-normalising distance
