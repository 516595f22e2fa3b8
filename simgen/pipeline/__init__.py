"""The generation pipeline, in the order data flows: layout -> furnish (arrangements, clutter)
-> settle -> light -> freespace / trajectory; build renders and writes one scene, corpus many,
through an executor. Generation stages know nothing of pixels."""
