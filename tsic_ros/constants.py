"""Physical constants shared by the controller's models and the virtual plant."""

# Standard gravity, m/s²: the plant's link and weight and the controller's gravity model
# must agree on it, or a right model would leave a residual.
GRAVITY_M_S2 = 9.81
