"""Fake Adafruit_PureIO: the I2C bus (smbus) under Adafruit_GPIO and Adafruit_PCA9685."""
