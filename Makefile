# endocal — build, test, bench, demo, install, deps.
#
#   make            release build of the library, endocal, polaris-sim and endocald
#   make MODE=debug debug build (-O0, -g3) into build/debug
#   make test       unit tests (release and ASan+UBSan), then integration scripts
#   make bench      benchmarks; prints tables and writes them to docs/
#   make demo       the whole cart on the emulated tracker and synthetic camera
#   make deps       installs the Debian 12 packages the build needs (quiet when present)
#   make deb        the Debian package, build/deb/endocal_VERSION_ARCH.deb (lintian-checked)
#   make hil        the cart booted: the .deb in a Debian 12 VM under systemd (root)
#
# Sources are found by directory, so adding a module needs no edit here:
#   src/core/*.c src/io/*.c src/daemon/*.c src/shim/*.cpp   -> $(BUILD)/libendocal.a
#   src/lcmtypes/*.lcm                                       -> generated C in $(BUILD)/gen
#   src/tools/NAME/*.c                                       -> $(BUILD)/bin/NAME
#   src/daemon/endocald.c (the daemon's main)                -> $(BUILD)/bin/endocald
#   src/link/*.c                                             -> every binary (not the library, not the tests)
#   tests/test_NAME.c or .cpp                                -> $(BUILD)/tests/test_NAME
# Extra link flags for one test: LDFLAGS_test_NAME = ...

MODE ?= release
SAN ?=
ifeq ($(MODE),debug)
  BUILD ?= build/debug
  OPT := -O0 -g3
else
  BUILD ?= build
  OPT := -O2 -g
endif
ifeq ($(SAN),1)
  OPT += -fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=all
endif

CC := gcc
CXX := g++
PKG_LIBS := opencv4 libserialport lcm libturbojpeg libpng jansson
# recursive (=) so pkg-config runs after `make deps` has installed the packages
PKG_CFLAGS = $(shell pkg-config --cflags eigen3 opencv4 lcm 2>/dev/null)
PKG_LDLIBS = $(shell pkg-config --libs $(PKG_LIBS) 2>/dev/null)

WARN := -Wall -Wextra -Werror -Wshadow -Wno-missing-field-initializers
CPPFLAGS := -Iinclude -I$(BUILD)/gen -D_GNU_SOURCE -MMD -MP
CFLAGS := -std=c11 $(WARN) $(OPT) -Wstrict-prototypes -Wmissing-prototypes
CXXFLAGS = -std=c++17 $(WARN) $(OPT) $(PKG_CFLAGS)
LDFLAGS := $(filter -fsanitize% -fno-sanitize%,$(OPT)) -Wl,--as-needed
LDLIBS = $(PKG_LDLIBS) -lcmocka -lpthread -lm
# The binaries (not the tests) link the OpenCV modules they call statically: calib3d
# (findChessboardCorners, solvePnP, calibrateCamera, calibrateHandEye) and what it needs,
# features2d, flann, imgproc (cornerSubPix), core. The linker takes only the archive
# members that are referenced, so no dynamic relocation of the shared OpenCV libraries at
# every start and no libGLX/X11 (core's OpenGL interop is answered by src/link/no_glx.c).
# Of libopencv_core's own dependencies (its NEEDED list: tbb, lapack, blas, z) LAPACK and
# BLAS are static too (reference LAPACK from liblapack-dev/libblas-dev, with the gfortran
# runtime it needs): loading liblapack.so.3, libblas, libgfortran and libquadmath cost
# ~2 ms of every start for a few routines; tbb and z stay shared.
# docs/architecture.md "Shared libraries" has the resulting list and the reasons.
CV_MODULES := calib3d features2d flann imgproc core
CV_STATIC = -Wl,-Bstatic $(CV_MODULES:%=-lopencv_%) -llapack -lblas -lgfortran -lquadmath -Wl,-Bdynamic \
  -ltbb -lz -ldl
BIN_LDLIBS = $(CV_STATIC) $(shell pkg-config --libs $(filter-out opencv4,$(PKG_LIBS)) 2>/dev/null) -lpthread -lm
BIN_OBJ = $(patsubst %.c,$(BUILD)/obj/%.o,$(wildcard src/link/*.c))
# test_alloc replaces the allocator to count every heap call of the calibration path (tests/test_alloc.c)
LDFLAGS_test_alloc = -ldl
LDFLAGS_test_ndi_driver = -Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc

LCM_DEFS := $(wildcard src/lcmtypes/*.lcm)
LCM_GEN_C = $(wildcard $(BUILD)/gen/endocal_*.c)

LIB_C := $(filter-out src/daemon/endocald.c,$(wildcard src/core/*.c src/io/*.c src/daemon/*.c))
LIB_CXX := $(wildcard src/shim/*.cpp)
LIB_OBJ := $(LIB_C:%.c=$(BUILD)/obj/%.o) $(LIB_CXX:%.cpp=$(BUILD)/obj/%.o)
LIB := $(BUILD)/libendocal.a

TOOLS := $(sort $(notdir $(patsubst %/,%,$(dir $(wildcard src/tools/*/*.c)))))
BINS := $(TOOLS:%=$(BUILD)/bin/%) $(if $(wildcard src/daemon/endocald.c),$(BUILD)/bin/endocald)

TEST_C := $(wildcard tests/test_*.c)
TEST_CXX := $(wildcard tests/test_*.cpp)
TESTS := $(TEST_C:tests/%.c=$(BUILD)/tests/%) $(TEST_CXX:tests/%.cpp=$(BUILD)/tests/%)

# Debian 12 packages: build, test and demo needs
DEB_PKGS := gcc g++ make pkg-config libopencv-dev libeigen3-dev libserialport-dev \
  libturbojpeg0-dev libpng-dev libtbb-dev zlib1g-dev liblapack-dev libblas-dev libgfortran-12-dev liblcm-dev liblcm-bin libglib2.0-dev libcmocka-dev systemd iproute2 util-linux jq \
  clang libclang-rt-14-dev \
  qemu-system-x86 busybox-static cpio kmod \
  librsvg2-bin libjansson-dev python3 python3-venv

# keep objects (they are intermediate files of the chained rules)
.SECONDARY:

# V=1 shows the full commands
Q := $(if $(V),,@)

.PHONY: all deps test unit unit-asan bench demo install clean pyenv
all: deps
	@$(MAKE) --no-print-directory build-all

.PHONY: build-all
build-all: $(BUILD)/gen/.stamp $(LIB) $(BINS) $(TESTS)

# The integrator's kit (docs/integration.md): the lcm-gen C of src/lcmtypes as a static
# library of its own (a client links it, not libendocal), and the Python package
# endocal_lcm, generated at build time (lcm-gen -p); the .lcm files are installed as they are.
LCM_KIT := $(BUILD)/libendocal-lcm.a $(BUILD)/py/endocal_lcm/__init__.py
build-all: $(LCM_KIT)
$(BUILD)/libendocal-lcm.a: $(LIB)
	@rm -f $@
	$(Q)ar rcs $@ $$(for f in $(BUILD)/gen/*.c; do echo $(BUILD)/obj/gen/$$(basename $$f .c).o; done)
# the types land in endocal_lcm.endocal (--package-prefix); our __init__ re-exports them
# and names the channels
$(BUILD)/py/endocal_lcm/__init__.py: $(LCM_DEFS) src/lcmtypes/python/__init__.py
	@rm -rf $(BUILD)/py && mkdir -p $(BUILD)/py
	$(Q)lcm-gen -p --ppath $(BUILD)/py --package-prefix endocal_lcm $(LCM_DEFS) >/dev/null
	$(Q)cp src/lcmtypes/python/__init__.py $@

# Installs what is missing, non-interactively; silent when all is there.
deps:
	@missing=""; for p in $(DEB_PKGS); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q 'ok installed' || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  sudo=""; [ "$$(id -u)" = 0 ] || sudo="sudo -n"; \
	  echo "deps: installing$$missing"; \
	  $$sudo env DEBIAN_FRONTEND=noninteractive apt-get update -qq >/dev/null && \
	  $$sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$missing >/dev/null \
	  || { echo "deps: apt-get failed (need root or passwordless sudo) for:$$missing" >&2; exit 1; }; \
	fi

$(BUILD)/gen/.stamp: $(LCM_DEFS)
	@mkdir -p $(BUILD)/gen/endocal
	$(Q)$(if $(LCM_DEFS),lcm-gen -c --c-cpath $(BUILD)/gen --c-hpath $(BUILD)/gen/endocal $(LCM_DEFS) >/dev/null)
	@touch $@

$(BUILD)/obj/gen/%.o: $(BUILD)/gen/%.c $(BUILD)/gen/.stamp
	@mkdir -p $(dir $@)
	$(Q)$(CC) $(CPPFLAGS) -I$(BUILD)/gen/endocal -std=c11 $(OPT) -w -c $< -o $@

$(BUILD)/obj/%.o: %.c | $(BUILD)/gen/.stamp
	@mkdir -p $(dir $@)
	@$(if $(V),,echo '  CC   $<')
	$(Q)$(CC) $(CPPFLAGS) $(CFLAGS) -c $< -o $@

$(BUILD)/obj/%.o: %.cpp | $(BUILD)/gen/.stamp
	@mkdir -p $(dir $@)
	@$(if $(V),,echo '  CXX  $<')
	$(Q)$(CXX) $(CPPFLAGS) $(CXXFLAGS) -c $< -o $@

# generated LCM C joins the library; its file list is known only after lcm-gen ran (listed by
# the shell: make's $(wildcard) caches the directory as it was before lcm-gen)
$(LIB): $(LIB_OBJ) $(BUILD)/gen/.stamp
	@$(MAKE) -s --no-print-directory lcm-objs
	@rm -f $@
	$(Q)ar rcs $@ $(LIB_OBJ) $$(for f in $(BUILD)/gen/*.c; do [ -f "$$f" ] && echo $(BUILD)/obj/gen/$$(basename $$f .c).o; done)

.PHONY: lcm-objs
lcm-objs: $(patsubst $(BUILD)/gen/%.c,$(BUILD)/obj/gen/%.o,$(wildcard $(BUILD)/gen/*.c))

.SECONDEXPANSION:
tool_objs = $(patsubst %.c,$(BUILD)/obj/%.o,$(wildcard src/tools/$(1)/*.c))
$(BUILD)/bin/%: $$(call tool_objs,$$*) $(LIB) $(BIN_OBJ)
	@mkdir -p $(dir $@)
	@$(if $(V),,echo '  LD   $@')
	$(Q)$(CXX) $(LDFLAGS) $(filter %.o,$^) $(LIB) $(BIN_LDLIBS) -o $@

$(BUILD)/bin/endocald: $(BUILD)/obj/src/daemon/endocald.o $(LIB) $(BIN_OBJ)
	@mkdir -p $(dir $@)
	@$(if $(V),,echo '  LD   $@')
	$(Q)$(CXX) $(LDFLAGS) $(filter %.o,$^) $(LIB) $(BIN_LDLIBS) -o $@

$(BUILD)/tests/%: $(BUILD)/obj/tests/%.o $(LIB)
	@mkdir -p $(dir $@)
	@$(if $(V),,echo '  LD   $@')
	$(Q)$(CXX) $(LDFLAGS) $< $(LIB) $(LDLIBS) $(LDFLAGS_$*) -o $@

# The README's test command: release unit tests, the same under ASan+UBSan, then
# integration scripts against the release binaries. Ends with "tests: N passed, N failed".
test: deps
	@$(MAKE) --no-print-directory pyenv
	@$(MAKE) --no-print-directory build-all
	@$(MAKE) --no-print-directory MODE=debug SAN=1 BUILD=$(BUILD)/asan build-all
	@tests/run.sh $(BUILD) $(BUILD)/asan

# The Python clients the integration tests run (the lcm binding, NDI's ndicapi: test-only,
# pinned in tests/python-requirements.txt) in a venv of Debian's python3, made once and
# kept while its stamp is newer than the pins. Offline it says so and the tests that need
# it skip; any other failure stops (tests/mkpyenv.sh).
pyenv: $(BUILD)/pyenv/.ok
	@:
$(BUILD)/pyenv/.ok: tests/python-requirements.txt tests/mkpyenv.sh
	@tests/mkpyenv.sh $(BUILD)/pyenv tests/python-requirements.txt

unit: all
	@tests/run.sh --unit-only $(BUILD)

bench: deps
	@$(MAKE) --no-print-directory build-all
	@tests/bench.sh $(BUILD)

demo: deps
	@$(MAKE) --no-print-directory build-all
	@tests/demo.sh $(BUILD)

PREFIX ?= /usr/local
DESTDIR ?=
SYSCONFDIR ?= /etc
UNITDIR ?= $(PREFIX)/lib/systemd/system
SYSUSERSDIR ?= $(PREFIX)/lib/sysusers.d
LIBEXECDIR ?= $(PREFIX)/lib/endocal
# the installed paths written into the units and the route script
INSTALL_PATHS = -e 's|/usr/local/sbin/endocald|$(PREFIX)/sbin/endocald|' -e 's|/usr/local/share/doc|$(PREFIX)/share/doc|' \
  -e 's|/usr/local/lib/endocal|$(LIBEXECDIR)|' -e 's|/etc/endocal/endocald.conf|$(SYSCONFDIR)/endocal/endocald.conf|'
# what install builds first: `all` (deps, then build-all); the package build (debian/rules)
# has its Build-Depends checked by dpkg-buildpackage and needs the programs only
INSTALL_PREREQ ?= all
.PHONY: build-bins
build-bins: $(BUILD)/gen/.stamp $(LIB) $(BINS) $(LCM_KIT)

install: $(INSTALL_PREREQ)
	install -d $(DESTDIR)$(PREFIX)/bin $(DESTDIR)$(PREFIX)/sbin
	install -m 0755 $(filter-out $(BUILD)/bin/endocald,$(BINS)) $(DESTDIR)$(PREFIX)/bin/
	$(if $(wildcard src/daemon/endocald.c),install -m 0755 $(BUILD)/bin/endocald $(DESTDIR)$(PREFIX)/sbin/)
	install -d $(DESTDIR)$(UNITDIR) $(DESTDIR)$(SYSUSERSDIR) $(DESTDIR)$(SYSCONFDIR)/endocal $(DESTDIR)$(LIBEXECDIR)
	sed $(INSTALL_PATHS) systemd/endocald.service > $(DESTDIR)$(UNITDIR)/endocald.service
	sed $(INSTALL_PATHS) systemd/endocal-lcm-route.service > $(DESTDIR)$(UNITDIR)/endocal-lcm-route.service
	sed $(INSTALL_PATHS) systemd/endocal-lcm-route > $(DESTDIR)$(LIBEXECDIR)/endocal-lcm-route
	chmod 0755 $(DESTDIR)$(LIBEXECDIR)/endocal-lcm-route
	chmod 0644 $(DESTDIR)$(UNITDIR)/endocald.service $(DESTDIR)$(UNITDIR)/endocal-lcm-route.service
	install -m 0644 systemd/endocal.sysusers $(DESTDIR)$(SYSUSERSDIR)/endocal.conf
	install -d $(DESTDIR)$(PREFIX)/share/doc/endocal
	install -m 0644 docs/operations.md $(DESTDIR)$(PREFIX)/share/doc/endocal/
	@# an operator's configuration is never overwritten
	[ -e $(DESTDIR)$(SYSCONFDIR)/endocal/endocald.conf ] || \
	  install -m 0644 systemd/endocald.conf $(DESTDIR)$(SYSCONFDIR)/endocal/endocald.conf

# The Debian package: `make deb` -> $(DEB_DIR)/endocal_VERSION_ARCH.deb (and its -dbgsym),
# built by dpkg-buildpackage with debhelper from what `make install` installs (debian/rules),
# then checked by lintian (no error allowed). Depends: from the programs' shared libraries
# (dh_shlibdeps). The unit is enabled and started, the sysusers file applied, by the
# package's maintainer scripts (dh_installsystemd, dh_installsysusers); /etc/endocal is a
# conffile. DEB_PKGS_DEB: the packaging tools, installed by `make deps-deb`.
DEB_PKGS_DEB := debhelper dpkg-dev fakeroot lintian
DEB_DIR ?= $(BUILD)/deb
DEB_VERSION = $(shell dpkg-parsechangelog -S Version)
DEB_ARCH = $(shell dpkg --print-architecture)
DEB_FILE = $(DEB_DIR)/endocal_$(DEB_VERSION)_$(DEB_ARCH).deb
.PHONY: deb deps-deb
deps-deb:
	@$(MAKE) --no-print-directory deps DEB_PKGS="$(DEB_PKGS) $(DEB_PKGS_DEB)"
deb: deps-deb
	@$(MAKE) --no-print-directory build-bins
	@mkdir -p $(DEB_DIR)
	@rm -f $(DEB_DIR)/endocal*_$(DEB_VERSION)_*
	$(Q)ENDOCAL_BUILD=$(BUILD) DEB_OUT=$(abspath $(DEB_DIR)) dpkg-buildpackage -b -us -uc --no-pre-clean \
	  --buildinfo-option=-u$(abspath $(DEB_DIR)) --buildinfo-file=$(abspath $(DEB_DIR))/endocal_$(DEB_VERSION)_$(DEB_ARCH).buildinfo \
	  --changes-option=-u$(abspath $(DEB_DIR)) --changes-file=$(abspath $(DEB_DIR))/endocal_$(DEB_VERSION)_$(DEB_ARCH).changes \
	  >$(DEB_DIR)/build.log 2>&1 || { tail -n 40 $(DEB_DIR)/build.log >&2; echo "deb: dpkg-buildpackage failed (log: $(DEB_DIR)/build.log)" >&2; exit 1; }
	$(Q)lintian --fail-on error --suppress-tags-from-file debian/lintian-ignore $(DEB_FILE) >$(DEB_DIR)/lintian.log 2>&1 || \
	  { cat $(DEB_DIR)/lintian.log >&2; echo "deb: lintian found errors" >&2; exit 1; }
	@echo "deb: $(DEB_FILE) ($$(du -h $(DEB_FILE) | cut -f1)); Depends: $$(dpkg-deb -f $(DEB_FILE) Depends)"
	@echo "deb: lintian: $$(grep -c '^E:' $(DEB_DIR)/lintian.log) errors, $$(grep -c '^W:' $(DEB_DIR)/lintian.log) warnings (log: $(DEB_DIR)/lintian.log)"

# The cart booted (tests/it_cart_vm.sh, README): a Debian 12 VM with the .deb installed.
# Not in `make test` (its budget). Needs root; skips where no VM can be had.
DEB_PKGS_HIL := debootstrap qemu-system-x86 e2fsprogs
.PHONY: hil deps-hil
deps-hil:
	@$(MAKE) --no-print-directory deps DEB_PKGS="$(DEB_PKGS) $(DEB_PKGS_DEB) $(DEB_PKGS_HIL)"
hil: deps-hil
	@$(MAKE) --no-print-directory build-bins
	@tests/it_cart_vm.sh $(BUILD)
# the kit; installed by `make install` too. endocal-lcm.pc is written with the final
# paths (not DESTDIR's): build a client against a staging tree with
# PKG_CONFIG_SYSROOT_DIR=DESTDIR PKG_CONFIG_PATH=DESTDIR$(LIBDIR)/pkgconfig
LIBDIR ?= $(PREFIX)/lib
INCLUDEDIR ?= $(PREFIX)/include
PYTHONDIR ?= $(PREFIX)/lib/python3/dist-packages
.PHONY: install-lcm
install: install-lcm
install-lcm: $(INSTALL_PREREQ)
	install -d $(DESTDIR)$(PREFIX)/share/endocal/lcmtypes $(DESTDIR)$(INCLUDEDIR)/endocal-lcm/endocal \
	  $(DESTDIR)$(LIBDIR)/pkgconfig $(DESTDIR)$(PYTHONDIR)/endocal_lcm/endocal \
	  $(DESTDIR)$(PREFIX)/share/doc/endocal/examples
	install -m 0644 $(LCM_DEFS) $(DESTDIR)$(PREFIX)/share/endocal/lcmtypes/
	install -m 0644 $(BUILD)/gen/endocal/*.h $(DESTDIR)$(INCLUDEDIR)/endocal-lcm/endocal/
	install -m 0644 $(BUILD)/libendocal-lcm.a $(DESTDIR)$(LIBDIR)/
	sed -e 's|@PREFIX@|$(PREFIX)|' -e 's|@LIBDIR@|$(LIBDIR)|' -e 's|@INCLUDEDIR@|$(INCLUDEDIR)|' \
	  -e 's|@VERSION@|'"$$(sed -n 's/^#define ENDOCAL_VERSION "\(.*\)"/\1/p' include/endocal/version.h)"'|' \
	  src/lcmtypes/endocal-lcm.pc.in >$(DESTDIR)$(LIBDIR)/pkgconfig/endocal-lcm.pc
	install -m 0644 $(BUILD)/py/endocal_lcm/*.py $(DESTDIR)$(PYTHONDIR)/endocal_lcm/
	install -m 0644 $(BUILD)/py/endocal_lcm/endocal/*.py $(DESTDIR)$(PYTHONDIR)/endocal_lcm/endocal/
	install -m 0644 docs/integration.md $(DESTDIR)$(PREFIX)/share/doc/endocal/
	install -m 0644 examples/lcm_client.c examples/lcm_client.py $(DESTDIR)$(PREFIX)/share/doc/endocal/examples/

clean:
	rm -rf $(BUILD)

-include $(shell find $(BUILD)/obj -name '*.d' 2>/dev/null)
