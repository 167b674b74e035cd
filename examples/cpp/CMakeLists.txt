# Builds the C++ example against the installed library (capi/install.sh), found by
# find_package (set CMAKE_PREFIX_PATH to the install prefix when it is not a system one).
cmake_minimum_required(VERSION 3.16)
project(mmgcn_stream_segment CXX)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
find_package(mmgcn 0.1 REQUIRED)
add_executable(stream_segment stream_segment.cpp)
target_link_libraries(stream_segment PRIVATE mmgcn::mmgcn)
