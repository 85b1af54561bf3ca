"""Assets, their site/area/machine hierarchy, trends and fleet health."""
