"""Selection on demos that end at their first success: short last segments."""
