"""Model-predictive control for any robot that offers the prediction-model interface (:mod:`.interface`)."""
