"""Tools that combine every layer (`tsic-demo`, `tsic-bench`); nothing imports them."""
