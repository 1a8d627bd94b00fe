"""The simulated control layer: a PyBullet cafeteria with a mobile manipulator, simulated people
and simulated recognisers whose measurements carry their own (calibrated) uncertainty.

Modules: ``layout`` (the map), ``localization`` (EKF pose), ``recognizer`` (calibrated n-best
speech and activity), ``ambient`` (slowly varying noise and occlusion), ``forcetorque`` (wrist
wrench), ``people`` (arrivals, intents, answers), ``world`` (PyBullet), ``skills`` (the five
skills behind ``layers.control.skills``).
"""
