# coman_fix_wheel_python_includes()
#
# The rosidl Python-generator targets exported by the PyPI ROS 2 wheels carry the include
# directories of the build machine (e.g. /opt/python/cp311-cp311/include/python3.11). CMake
# refuses imported targets whose include directories do not exist. For every imported target
# of this directory whose include directories name a missing path, replace that entry with the
# matching directory of the Python interpreter we build with (Python3_INCLUDE_DIRS, numpy's
# include dir). Targets whose paths exist (any apt or source ROS install) are left untouched.
function(coman_fix_wheel_python_includes)
  find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module)
  execute_process(
    COMMAND "${Python3_EXECUTABLE}" -c "import numpy; print(numpy.get_include())"
    OUTPUT_VARIABLE _numpy_include OUTPUT_STRIP_TRAILING_WHITESPACE
    RESULT_VARIABLE _numpy_rc)
  if(NOT _numpy_rc EQUAL 0)
    message(FATAL_ERROR "coman_valve_msgs: numpy is not importable by ${Python3_EXECUTABLE}")
  endif()
  get_property(_targets DIRECTORY PROPERTY IMPORTED_TARGETS)
  set(_fixed 0)
  foreach(_target IN LISTS _targets)
    get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT _dirs)
      continue()
    endif()
    set(_new_dirs "")
    set(_changed FALSE)
    foreach(_dir IN LISTS _dirs)
      if(_dir MATCHES "^\\$<" OR EXISTS "${_dir}")
        list(APPEND _new_dirs "${_dir}")
      elseif(_dir MATCHES "numpy")
        list(APPEND _new_dirs "${_numpy_include}")
        set(_changed TRUE)
      elseif(_dir MATCHES "include/python3")
        list(APPEND _new_dirs ${Python3_INCLUDE_DIRS})
        set(_changed TRUE)
      else()
        list(APPEND _new_dirs "${_dir}")
      endif()
    endforeach()
    if(_changed)
      list(REMOVE_DUPLICATES _new_dirs)
      set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_new_dirs}")
      math(EXPR _fixed "${_fixed} + 1")
    endif()
  endforeach()
  if(_fixed GREATER 0)
    message(STATUS "coman_valve_msgs: repointed Python include dirs of ${_fixed} imported wheel targets "
                   "to ${Python3_INCLUDE_DIRS} and ${_numpy_include}")
  endif()
endfunction()
