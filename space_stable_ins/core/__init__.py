"""Pure numerical core: no ROS import anywhere below this package."""
