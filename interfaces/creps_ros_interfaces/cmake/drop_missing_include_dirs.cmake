# The ROS 2 Python wheels' CMake exports name include directories of the machine they
# were built on (the manylinux image's Python and numpy headers under /opt/python).
# CMake refuses an imported target with a non-existent include directory, so this
# drops such directories from every imported target of the calling directory. The
# generated Python extensions get this machine's Python and numpy headers from
# rosidl_generator_py's own find_package(Python3 ... Development NumPy).
function(drop_missing_include_dirs)
  get_property(targets DIRECTORY PROPERTY IMPORTED_TARGETS)
  foreach(target IN LISTS targets)
    get_target_property(dirs ${target} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT dirs)
      continue()
    endif()
    set(kept "")
    set(dropped FALSE)
    foreach(dir IN LISTS dirs)
      if(dir MATCHES "^\\$<" OR EXISTS "${dir}")
        list(APPEND kept "${dir}")
      else()
        set(dropped TRUE)
      endif()
    endforeach()
    if(dropped)
      set_target_properties(${target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${kept}")
    endif()
  endforeach()
endfunction()
