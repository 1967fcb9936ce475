"""Sensor calibration: scalar-field (Thin-Shell) fits, magnetometer, gyro, alignment, inclinometer,
static intervals and noise characterisation (thesis section 5.2)."""
