"""The target: a virtual dSPACE DS1103/DS1104-style controller board.

A fixed-step task, triggered by the bench's measurement frame of each sample, scales the
board's ADC and encoder readings, runs the estimators (plug-ins chosen by name) and the
field-oriented controller, and answers with PWM duties. This package never imports
``host``: the two meet only on the bus, through the frames of ``dbc/rig.dbc``.
"""
