cmake_minimum_required(VERSION 3.16)
project(ct_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/MeshIdentity.msg"
  "msg/ContactPatch.msg"
  "msg/ContactFrame.msg"
  "msg/ContactTimeSeries.msg"
  "msg/PatchEvent.msg"
  "msg/ScanView.msg"
  "msg/ReconstructionQuality.msg"
  "msg/TrackingError.msg"
  "srv/Interpolate.srv"
  "srv/GetContactFrame.srv"
  "action/Rotate.action"
  "action/Scan.action"
  "action/Reconstruct.action"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs
)

# The PyPI ROS wheels export the include path of the host they were built on
# (/opt/python/cp311-cp311/include/python3.11), which CMake rejects as a non-existent
# INTERFACE_INCLUDE_DIRECTORIES entry. Dropping entries that do not exist is a no-op on a
# regular ROS 2 install, so upstream builds stay untouched.
get_directory_property(_ct_imported_targets IMPORTED_TARGETS)
foreach(_target IN LISTS _ct_imported_targets)
  get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(_dirs)
    set(_existing "")
    foreach(_dir IN LISTS _dirs)
      if(_dir MATCHES "^\\$<" OR EXISTS "${_dir}")
        list(APPEND _existing "${_dir}")
      endif()
    endforeach()
    set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_existing}")
  endif()
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
