"""The plant and what it measures: the unicycle's exact flow and tracking law (model), the
reference trajectory (reference), the sensor with its noise and losses (sensor)."""
