/*
 * alloc_count.h — counts the heap calls of a whole test process: the allocator itself
 * (malloc, calloc, realloc, free, memalign, posix_memalign, aligned_alloc, valloc,
 * pvalloc) is defined here, forwarding to glibc's __libc_* entry points. The dynamic
 * linker binds every reference in the process to these definitions, so the shared
 * libraries' allocations are counted too (libstdc++'s operator new, OpenCV's aligned
 * buffers, glibc's own strdup, fopen...: glibc calls malloc through its PLT so that a
 * replacement sees them). Used by test_alloc.c (the calibration path) and
 * test_daemon_alloc.c (the daemon's loop).
 *
 * Include it in exactly one file of a test executable, and not in a sanitizer build
 * (the sanitizers own the allocator: see ALLOC_COUNTING). It defines, static:
 *   armed    counting is on while non-zero; set it around what is measured (the test
 *            framework allocates too). Per thread when ALLOC_COUNT_PER_THREAD is defined
 *            before the include (only the thread that arms it is counted: the daemon's
 *            loop, not its workers), else for every thread of the process.
 *   n_alloc  allocations counted (malloc, calloc, realloc and the aligned ones)
 *   n_free   free calls counted on a non-NULL pointer
 * Counts are added atomically (another thread may allocate while armed); volatile,
 * because GCC takes malloc for a builtin that touches no user memory and would move
 * these loads and stores across the calls they count.
 */
#ifndef ENDOCAL_TESTS_ALLOC_COUNT_H
#define ENDOCAL_TESTS_ALLOC_COUNT_H

#include <errno.h>
#include <stddef.h>

#if defined(__SANITIZE_ADDRESS__)
#define ALLOC_COUNTING 0
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
#define ALLOC_COUNTING 0
#endif
#endif
#ifndef ALLOC_COUNTING
#define ALLOC_COUNTING 1
#endif

#ifdef ALLOC_COUNT_PER_THREAD
static __thread volatile int armed;
#else
static volatile int armed;
#endif
static volatile unsigned long n_alloc, n_free;

#if ALLOC_COUNTING
void *__libc_malloc(size_t n);
void *__libc_calloc(size_t k, size_t n);
void *__libc_realloc(void *p, size_t n);
void __libc_free(void *p);
void *__libc_memalign(size_t a, size_t n);

void *malloc(size_t n);
void *calloc(size_t k, size_t n);
void *realloc(void *p, size_t n);
void free(void *p);
void *memalign(size_t a, size_t n);
int posix_memalign(void **out, size_t a, size_t n);
void *aligned_alloc(size_t a, size_t n);
void *valloc(size_t n);
void *pvalloc(size_t n);

static void count(void)
{
	if (armed)
		__atomic_add_fetch(&n_alloc, 1, __ATOMIC_RELAXED);
}

void *malloc(size_t n)
{
	count();
	return __libc_malloc(n);
}

void *calloc(size_t k, size_t n)
{
	count();
	return __libc_calloc(k, n);
}

void *realloc(void *p, size_t n)
{
	count();
	return __libc_realloc(p, n);
}

void free(void *p)
{
	if (armed && p)
		__atomic_add_fetch(&n_free, 1, __ATOMIC_RELAXED);
	__libc_free(p);
}

void *memalign(size_t a, size_t n)
{
	count();
	return __libc_memalign(a, n);
}

int posix_memalign(void **out, size_t a, size_t n)
{
	count();
	if (a < sizeof(void *) || (a & (a - 1)))
		return EINVAL;
	void *p = __libc_memalign(a, n);
	if (!p)
		return ENOMEM;
	*out = p;
	return 0;
}

void *aligned_alloc(size_t a, size_t n)
{
	count();
	return __libc_memalign(a, n);
}

void *valloc(size_t n)
{
	count();
	return __libc_memalign(4096, n);
}

void *pvalloc(size_t n)
{
	count();
	return __libc_memalign(4096, (n + 4095) & ~(size_t)4095);
}
#endif

#endif
