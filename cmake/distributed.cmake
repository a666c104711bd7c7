# matryoshka-mpi (issue 13): the distributed library over MPI, its thin program, and its tests.
# Included from CMakeLists.txt when find_package(MPI) found MPI's C++ bindings.
file(GLOB distributed_sources CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/src/distributed/*.cpp)
add_library(matryoshka_distributed STATIC ${distributed_sources})
target_link_libraries(matryoshka_distributed PUBLIC matryoshka_lib MPI::MPI_CXX)

# The render flags are the CLI's own (tools/render_commands.cpp). --as-needed: the importers'
# libraries (OpenVDB, HDF5) and the viewer's are not loaded by every rank at start-up.
add_executable(matryoshka-mpi ${CMAKE_SOURCE_DIR}/tools/mpi/matryoshka_mpi.cpp ${CMAKE_SOURCE_DIR}/tools/render_commands.cpp
               ${CMAKE_SOURCE_DIR}/tools/json_commands.cpp)
target_include_directories(matryoshka-mpi PRIVATE ${CMAKE_SOURCE_DIR}/tools)
target_link_libraries(matryoshka-mpi PRIVATE matryoshka_distributed)
target_link_options(matryoshka-mpi PRIVATE -Wl,--as-needed)

if(MATRYOSHKA_BUILD_TESTS)
  find_program(MATRYOSHKA_MPIRUN NAMES mpirun mpiexec HINTS ${MPIEXEC_EXECUTABLE})
  file(GLOB distributed_tests CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/tests/distributed/*.cpp)
  add_executable(matryoshka_mpi_tests ${distributed_tests} ${CMAKE_SOURCE_DIR}/tests/test_support.cpp)
  target_link_libraries(matryoshka_mpi_tests PRIVATE matryoshka_distributed GTest::gtest GTest::gtest_main)
  target_include_directories(matryoshka_mpi_tests PRIVATE ${CMAKE_SOURCE_DIR}/tests)
  # The mpirun-driven tests run in the Release stage only: under ASan+UBSan, Open MPI's own
  # allocations at MPI_Init/MPI_Finalize are reported as leaks. The MPI-free parts (partition,
  # ghost parts and files, the compositing schedule) run under the sanitizers too.
  if(MATRYOSHKA_MPIRUN AND NOT MATRYOSHKA_SANITIZE)
    set(mpirun_for_tests ${MATRYOSHKA_MPIRUN})
  else()
    set(mpirun_for_tests "")
  endif()
  target_compile_definitions(matryoshka_mpi_tests PRIVATE
    MATRYOSHKA_SHARED_DATA="${CMAKE_SOURCE_DIR}/../shared/data"
    MATRYOSHKA_CLI="$<TARGET_FILE:matryoshka>"
    MATRYOSHKA_MPI_CLI="$<TARGET_FILE:matryoshka-mpi>"
    MATRYOSHKA_MPIRUN="${mpirun_for_tests}")
  add_dependencies(matryoshka_mpi_tests matryoshka matryoshka-mpi)
  gtest_discover_tests(matryoshka_mpi_tests TEST_PREFIX "" DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120)
endif()
