/*
 * no_glx.c — the answers of a process without OpenGL to the three GLX calls in OpenCV
 * core's OpenGL interop (gl_core_3_1.cpp, opengl.cpp), linked into the binaries only.
 *
 * The binaries link OpenCV statically (Makefile, CV_STATIC) and never use cv::ogl; but
 * the archive members that calib3d pulls in refer to these symbols, and resolving them
 * from libGLX.so.0 would map libGLX, libGLdispatch, libX11, libxcb, libXau, libXdmcp,
 * libbsd and libmd into the daemon for nothing. endocal has no GL context, so these are
 * not stand-ins but the true answers: no current context, no current display, no such
 * function (glXGetProcAddressARB's NULL). The declarations follow <GL/glx.h> without
 * including it (no GL headers at build time).
 */
#include <stddef.h>

typedef void (*glx_proc)(void);

glx_proc glXGetProcAddressARB(const unsigned char *name);
void *glXGetCurrentContext(void);
void *glXGetCurrentDisplay(void);

glx_proc glXGetProcAddressARB(const unsigned char *name)
{
	(void)name;
	return NULL;
}

void *glXGetCurrentContext(void)
{
	return NULL;
}

void *glXGetCurrentDisplay(void)
{
	return NULL;
}
