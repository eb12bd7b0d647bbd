"""The sensors behind the sensor frames: the part numbers' datasheet values.

The wire's scaling and ranges are the DBC's; what the sensors are is this: the plant simulates
these noise figures (its truth) and the ECU assumes them unless told otherwise. Both import
them from here, the one place they are written (typical automotive parts).
"""

#: body accelerometer noise density, g/sqrt(Hz)
BODY_NOISE_DENSITY = 100e-6

#: wheel (unsprung mass) accelerometer noise density, g/sqrt(Hz)
WHEEL_NOISE_DENSITY = 300e-6

#: ride-height (suspension deflection) sensor noise, m RMS per sample at the SENS_HEIGHT rate: a
#: contactless Hall angle sensor on the control arm (about 0.03 deg RMS on a 100 mm lever). The wire
#: rounds it to the DBC's resolution (10 um), which adds ``lsb^2/12``.
HEIGHT_NOISE_STD = 50e-6
