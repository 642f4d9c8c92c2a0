"""i-PID model-free control of nonholonomic wheeled robots (Ma, Zheng, Perruquetti, Qiu)."""
