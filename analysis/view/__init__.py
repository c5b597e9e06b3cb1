"""What a run looks like in the tools robotics people use (issue 24): the frames every view
draws from (:mod:`analysis.view.frames`), the Foxglove topics of the live view and of MCAP
files (:mod:`analysis.view.topics`) and ROS 2 bags (:mod:`analysis.view.rosbag`)."""
