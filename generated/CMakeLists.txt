# CMake build of the static library and the example:
#   cmake -S . -B build [-DTRACE_FLOAT=ON] [-DTRACE_HALF_WEIGHTS=ON] && cmake --build build
cmake_minimum_required(VERSION 3.13)
project(trace C)

option(TRACE_FLOAT "single precision (float) build" OFF)
option(TRACE_HALF_WEIGHTS "MLP weights stored as IEEE half patterns (a half-precision set)" OFF)

add_library(trace STATIC
    src/trace_decide.c src/trace_detect.c src/trace_minsnap.c src/trace_models.c
    src/trace_data.c src/trace_compat.c src/trace_loop.c)
target_include_directories(trace PUBLIC include PRIVATE src)
set_target_properties(trace PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
target_compile_options(trace PRIVATE -Wall -Wextra -pedantic -ffp-contract=off)
if(TRACE_FLOAT)
    target_compile_definitions(trace PUBLIC TRACE_FLOAT)
endif()
if(TRACE_HALF_WEIGHTS)
    target_compile_definitions(trace PRIVATE TRACE_HALF_WEIGHTS)
endif()
find_library(M_LIBRARY m)
if(M_LIBRARY)
    target_link_libraries(trace PUBLIC ${M_LIBRARY})
endif()

add_executable(example examples/main.c)
target_link_libraries(example PRIVATE trace)
set_target_properties(example PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
