# Injected into every ament_cmake package with -DCMAKE_PROJECT_INCLUDE (see Makefile).
#
# The ROS 2 message wheels on PyPI export *__rosidl_generator_py targets whose
# INTERFACE_INCLUDE_DIRECTORIES name the wheel build machine's interpreter
# (/opt/python/cp311-cp311/...). CMake refuses to generate with non-existent include paths,
# so at the end of configure we rewrite those two paths to this interpreter's include
# directory and numpy's include directory. Nothing outside the build tree is modified.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)

function(dmdsm_fix_wheel_includes)
  get_property(_targets DIRECTORY "${CMAKE_SOURCE_DIR}" PROPERTY IMPORTED_TARGETS)
  foreach(_t IN LISTS _targets)
    get_target_property(_inc ${_t} INTERFACE_INCLUDE_DIRECTORIES)
    if(_inc AND "${_inc}" MATCHES "/opt/python/cp311-cp311")
      set(_new "")
      foreach(_d IN LISTS _inc)
        if(_d MATCHES "numpy/_core/include$")
          list(APPEND _new "${Python3_NumPy_INCLUDE_DIRS}")
        elseif(_d MATCHES "^/opt/python/cp311-cp311/include/python3\\.11$")
          list(APPEND _new "${Python3_INCLUDE_DIRS}")
        else()
          list(APPEND _new "${_d}")
        endif()
      endforeach()
      set_target_properties(${_t} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_new}")
    endif()
  endforeach()
endfunction()

cmake_language(DEFER DIRECTORY "${CMAKE_SOURCE_DIR}" CALL dmdsm_fix_wheel_includes)
