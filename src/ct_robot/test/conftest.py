"""ct_robot tests: import ct_robot first, so MuJoCo picks its headless GL backend (EGL) before a test imports it."""
import ct_robot  # noqa: F401
