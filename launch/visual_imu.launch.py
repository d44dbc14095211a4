"""Start blur_imu_node beside a camera driver (ROS 2 installs with launch_ros).

    ros2 launch blur_imu_ros visual_imu.launch.py image:=/camera/image_raw camera_info:=/camera/camera_info
    ros2 launch blur_imu_ros visual_imu.launch.py params_file:=/path/to/my_params.yaml use_sim_time:=true

Arguments: params_file (default: the package's config/params.yaml), image, image_compressed, camera_info,
imu, twist, twist_with_covariance (topic remappings), namespace, use_sim_time.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription

REMAPPINGS = {
    # launch argument: (node's topic, default remapping target)
    "image": ("image", "/camera/image_raw"),
    "image_compressed": ("image/compressed", "/camera/image_raw/compressed"),
    "camera_info": ("camera_info", "/camera/camera_info"),
    "imu": ("imu/data_raw", "imu/data_raw"),
    "twist": ("twist", "twist"),
    "twist_with_covariance": ("twist_with_covariance", "twist_with_covariance"),
}


def generate_launch_description() -> LaunchDescription:
    default_params = os.path.join(get_package_share_directory("blur_imu_ros"), "config", "params.yaml")
    arguments = [
        DeclareLaunchArgument("params_file", default_value=default_params, description="ROS 2 parameter file"),
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the node and its topics"),
        DeclareLaunchArgument("use_sim_time", default_value="false", description="use /clock (bag playback)"),
    ]
    arguments += [
        DeclareLaunchArgument(arg, default_value=target, description=f"topic that the node's {topic} is remapped to")
        for arg, (topic, target) in REMAPPINGS.items()
    ]
    node = Node(
        package="blur_imu_ros",
        executable="node",
        name="blur_imu_node",
        namespace=LaunchConfiguration("namespace"),
        output="screen",
        emulate_tty=True,
        parameters=[LaunchConfiguration("params_file"), {"use_sim_time": LaunchConfiguration("use_sim_time")}],
        remappings=[(topic, LaunchConfiguration(arg)) for arg, (topic, _) in REMAPPINGS.items()],
    )
    return LaunchDescription([*arguments, node])
