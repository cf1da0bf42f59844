"""PTF (Yang et al., IJCAI 2020) on asynchronous A3C and PPO: the algorithms, as pure functions and modules."""
