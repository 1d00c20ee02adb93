"""The shared physics: the Flexible Ring Tire Model (:mod:`.frtm`) and the contact patch (:mod:`.contact`).

Used by the simulator (forward) and the estimator (inversion); owned by neither.
"""
