package mpcclient

import (
	"bytes"
	"errors"
	"io"
	"net"
	"strings"
	"testing"
	"time"
)

// fakeUDP answers the doc's requests with the doc's replies (request id
// patched in), sends a stale reply first, and ignores unknown datagrams.
func fakeUDP(t *testing.T, vs map[string][]byte) (string, func()) {
	t.Helper()
	pc, err := net.ListenPacket("udp", "127.0.0.1:0")
	if err != nil {
		t.Fatal(err)
	}
	strip := func(b []byte) []byte { c := append([]byte{}, b...); copy(c[8:12], []byte{0, 0, 0, 0}); return c }
	answers := []struct{ req, rep []byte }{
		{strip(vs["ping"]), vs["pong"]},
		{strip(vs["solve-request"]), vs["solve-reply"]},
		{strip(vs["solve-request-wrong-count"]), vs["error-reply"]},
	}
	done := make(chan struct{})
	go func() {
		defer close(done)
		buf := make([]byte, 65536)
		for {
			n, addr, err := pc.ReadFrom(buf)
			if err != nil {
				return
			}
			req := buf[:n]
			for _, a := range answers {
				if n == len(a.req) && bytes.Equal(strip(req), a.req) {
					stale := append([]byte{}, a.rep...)
					copy(stale[8:12], []byte{0xff, 0xff, 0xff, 0x7f})
					pc.WriteTo(stale, addr)
					rep := append([]byte{}, a.rep...)
					copy(rep[8:12], req[8:12])
					pc.WriteTo(rep, addr)
				}
			}
		}
	}()
	return pc.LocalAddr().String(), func() { pc.Close(); <-done }
}

func TestUDPClientAgainstFake(t *testing.T) {
	vs := loadVectors(t)
	addr, stop := fakeUDP(t, vs)
	defer stop()
	c, err := DialUDP(addr, 500*time.Millisecond)
	if err != nil {
		t.Fatal(err)
	}
	defer c.Close()
	p, err := c.Ping()
	if err != nil || p.Name != "fake" || p.Np != 3 || p.Nz != 4 {
		t.Fatalf("ping: %+v %v", p, err)
	}
	pen := 100.0
	r, err := c.Solve(Request{Parameter: []float64{1, -2, 0.5}, InitialGuess: make([]float64, 4), InitialPenalty: &pen})
	if err != nil || r.Cost != 6.25 || r.Solution[3] != -1 || r.RequestID != 2 {
		t.Fatalf("solve: %+v %v", r, err)
	}
	_, err = c.Solve(Request{Parameter: []float64{1, 2}})
	var se *ServerError
	if !errors.As(err, &se) || se.Code != CodeParameters {
		t.Fatalf("wrong count: %v", err)
	}
	c.Timeout = 50 * time.Millisecond
	if _, err := c.Solve(Request{Parameter: []float64{5}}); !errors.Is(err, ErrTimeout) {
		t.Fatalf("unanswered request: %v", err)
	}
}

// fakeTCP serves one canned reply per connection after reading the request to EOF.
func fakeTCP(t *testing.T, reply func(req string) string) (string, func()) {
	t.Helper()
	ln, err := net.Listen("tcp", "127.0.0.1:0")
	if err != nil {
		t.Fatal(err)
	}
	done := make(chan struct{})
	go func() {
		defer close(done)
		for {
			conn, err := ln.Accept()
			if err != nil {
				return
			}
			conn.SetDeadline(time.Now().Add(2 * time.Second))
			req, _ := io.ReadAll(conn)
			io.WriteString(conn, reply(string(req)))
			conn.Close()
		}
	}()
	return ln.Addr().String(), func() { ln.Close(); <-done }
}

func TestTCPClientAgainstFake(t *testing.T) {
	seen := make(chan string, 8)
	addr, stop := fakeTCP(t, func(req string) string {
		seen <- req
		switch {
		case strings.HasPrefix(req, `{"Ping":`):
			return `{"Pong":7}`
		case strings.Contains(req, `"parameter":[1,2]`):
			return `{"type":"Error","code":3003,"message":"wrong number of parameters: provided 2, expected 3"}`
		default:
			return `{"exit_status":"NotConvergedIterations","num_outer_iterations":1,"num_inner_iterations":2,` +
				`"last_problem_norm_fpr":9.9999999999999995e-07,"delta_y_norm_over_c":0,"f2_norm":0,` +
				`"solve_time_ms":0.25,"penalty":10,"solution":[1,2,3,3],"lagrange_multipliers":[0.5],"cost":23}`
		}
	})
	defer stop()
	c := NewTCP(addr, time.Second)
	if n, err := c.Ping(7); err != nil || n != 7 {
		t.Fatalf("ping %d %v", n, err)
	}
	r, err := c.Run(RunRequest{Parameter: []float64{1, 2, 0.1}})
	if err != nil {
		t.Fatal(err)
	}
	if r.Status != 1 || r.LastProblemNormFpr != 1e-6 || r.Cost != 23 || len(r.Solution) != 4 {
		t.Fatalf("run: %+v", *r)
	}
	<-seen // the ping
	if last := <-seen; last != `{"Run":{"parameter":[1,2,0.1],"initial_guess":null,"initial_lagrange_multipliers":null,"initial_penalty":null}}` {
		t.Fatalf("request text %s", last)
	}
	_, err = c.Run(RunRequest{Parameter: []float64{1, 2}})
	<-seen
	var se *ServerError
	if !errors.As(err, &se) || se.Code != CodeParameters {
		t.Fatalf("error reply: %v", err)
	}
}
