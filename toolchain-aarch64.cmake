# Cross-compiling for NVIDIA Jetson (aarch64, Ubuntu-based JetPack) with Debian's aarch64-linux-gnu
# toolchain. Libraries (Cyclone DDS, inih) come from Debian multiarch (:arm64 packages); Eigen is
# header-only. Host tools (idlc, Python/cantools) stay the host's. ctest runs the aarch64 binaries under
# qemu-aarch64-static (there is no binfmt registration here, so the emulator is named explicitly).
#   cmake -S . -B build-aarch64 -DCMAKE_TOOLCHAIN_FILE=toolchain-aarch64.cmake   (scripts/cross-build.sh)
set(CMAKE_SYSTEM_NAME Linux)
set(CMAKE_SYSTEM_PROCESSOR aarch64)
set(CMAKE_C_COMPILER aarch64-linux-gnu-gcc)
set(CMAKE_CXX_COMPILER aarch64-linux-gnu-g++)
set(CMAKE_LIBRARY_ARCHITECTURE aarch64-linux-gnu)
set(CMAKE_FIND_ROOT_PATH /usr/aarch64-linux-gnu /)
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_PACKAGE ONLY)
set(CMAKE_CROSSCOMPILING_EMULATOR "qemu-aarch64-static;-L;/usr/aarch64-linux-gnu")
# pkg-config must look at the arm64 .pc files (inih), not the host's.
set(ENV{PKG_CONFIG_LIBDIR} "/usr/lib/aarch64-linux-gnu/pkgconfig:/usr/share/pkgconfig")
set(Eigen3_DIR /usr/share/eigen3/cmake CACHE PATH "Eigen is header-only: the host's config serves")
